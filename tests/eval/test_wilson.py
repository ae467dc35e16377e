"""The Wilson score interval against published values (Newcombe 1998, Statist. Med. 17:857, Table I,
method 3: the score interval without continuity correction)."""
import pytest

from pimd.eval_stats import wilson_interval


@pytest.mark.parametrize("k, n, low, high", [
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0000, 0.1611),
    (1, 29, 0.0061, 0.1718),
])
def test_newcombes_examples(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=5e-5) and hi == pytest.approx(high, abs=5e-5)


def test_symmetry_and_bounds():
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and lo == pytest.approx(1 - wilson_interval(0, 20)[1], abs=1e-12)
    lo, hi = wilson_interval(10, 20)
    assert lo == pytest.approx(1 - hi, abs=1e-12) and lo < 0.5 < hi
    assert wilson_interval(19, 20)[0] > wilson_interval(18, 20)[0]  # one more success lifts the bound


@pytest.mark.parametrize("k, n", [(0, 0), (3, 2), (-1, 5)])
def test_impossible_counts_are_refused(k, n):
    with pytest.raises(ValueError, match=f"{k} successes in {n} trials"):
        wilson_interval(k, n)

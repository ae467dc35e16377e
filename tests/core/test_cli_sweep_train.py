"""pimd-train flags found wrong by the CLI sweep: one line, exit 2 (130 for Ctrl-C), no traceback."""
import pytest

from pimd.train.cli import main


@pytest.mark.parametrize("argv, says", [
    (["--seed=-1"], "--seed -1: needs an integer from 0 to 2**63 - 1"),  # was numpy's ValueError
    (["--seed", str(2**64)], f"--seed {2**64}: needs an integer from 0 to 2**63 - 1"),  # was torch's overflow
    (["--threads", "100000"], "--threads 100000: more than 4 per CPU"),  # hung in the physics pool
])
def test_bad_flags_are_one_line_before_any_work(tmp_path, capsys, argv, says):
    out = tmp_path / "run"
    assert main(["--robot", "h1", "--iterations", "1", "--num-envs", "4", "--quiet", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pimd-train: ") and says in err and "\n" not in err, err
    assert not out.exists()


def test_ctrl_c_is_one_line_and_exit_130(tmp_path, capsys, monkeypatch):
    """Ctrl-C printed a KeyboardInterrupt traceback."""
    import pimd.train.runner as runner

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner.Runner, "learn", interrupted)
    out = tmp_path / "run"
    assert main(["--robot", "h1", "--iterations", "1", "--num-envs", "4", "--quiet", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip()
    assert err == f"pimd-train: interrupted (checkpoints so far in {out})", err

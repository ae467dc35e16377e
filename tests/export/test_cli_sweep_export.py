"""pimd-export flags found wrong by the CLI sweep: one line, exit 2 (130 for Ctrl-C), nothing half-written."""
import pytest

from pimd.export.cli import main


def _refused(capsys, argv, says):
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and says in err, err


def test_a_negative_or_huge_seed_is_one_line_not_a_numpy_traceback(tmp_path, capsys):
    for seed in ("-1", str(2**64)):
        _refused(capsys, ["--stand", "--robot", "h1", "-o", tmp_path / "s", f"--seed={seed}"],
                 f"pimd-export: --seed {seed}: needs an integer from 0 to 2**63 - 1")
    assert not list(tmp_path.iterdir())


def test_a_huge_check_count_is_refused_before_it_fills_the_memory(tmp_path, capsys):
    """--check 10**14 built 10**14 batches in memory before the first parity run."""
    _refused(capsys, ["--stand", "--robot", "h1", "-o", tmp_path / "s", "--check", 10**14],
             "pimd-export: --check 100000000000000: needs 1 to 10000 batches")


@pytest.mark.parametrize("argv, says", [
    (["--inspect", "x.pt", "-o", "y"], "-o y: means nothing with --inspect"),
    (["--inspect", "x.pt", "--robot", "h1"], "--robot h1: means nothing with --inspect"),
    (["--stand", "--robot", "h1", "--contract", "c.yaml"], "--contract c.yaml: means nothing with --stand"),
    (["--stand", "--robot", "h1", "--recorded", "r.npz"], "--recorded r.npz: means nothing with --stand"),
])
def test_a_flag_the_mode_would_ignore_is_refused(argv, says, capsys):
    """--stand --recorded FILE ran no comparison on the recording, and said nothing."""
    _refused(capsys, argv, says)


def test_ctrl_c_after_the_artifacts_are_written_removes_them(tmp_path, capsys, monkeypatch):
    """Artifacts not yet proven equal to the network stayed behind, next to no parity report."""
    import pimd.export.pipeline as pipeline

    def interrupted(*args, **kwargs):
        assert (tmp_path / "s.onnx").exists() and (tmp_path / "s.pt").exists()
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run_parity", interrupted)
    (tmp_path / "keep.txt").write_text("not ours")
    assert main(["--stand", "--robot", "h1", "-o", str(tmp_path / "s"), "--check", "1"]) == 130
    err = capsys.readouterr().err.strip()
    assert err.startswith("pimd-export: interrupted; removed ") and "\n" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]

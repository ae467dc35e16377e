"""pimd-train flags found wrong by the CLI sweep: one line, exit 2 (130 for Ctrl-C), no traceback."""
import pytest

from pimd.train.cli import main


@pytest.mark.parametrize("argv, says", [
    (["--seed=-1"], "--seed -1: needs an integer from 0 to 2**63 - 1"),  # was numpy's ValueError
    (["--seed", str(2**64)], f"--seed {2**64}: needs an integer from 0 to 2**63 - 1"),  # was torch's overflow
    (["--threads", "100000"], "--threads 100000: more than 4 per CPU"),  # hung in the physics pool
    (["--num-envs", str(10**11)], f"--num-envs {10**11}: at most 65536"),  # minutes of model copies, then a crash
    (["--set", f"env.num_envs={10**11}"], f"field 'env.num_envs': {10**11} is more than 65536"),  # the flag's cap, bypassed
])
def test_bad_flags_are_one_line_before_any_work(tmp_path, capsys, argv, says):
    out = tmp_path / "run"
    assert main(["--robot", "h1", "--iterations", "1", "--quiet", "--out", str(out), *argv]) == 2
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


def test_flags_a_resumed_run_would_ignore_are_refused(tmp_path, capsys):
    """`--resume CK --num-envs 256` (or --seed, --terrain ...) resumed with the checkpoint's values, saying nothing."""
    ck = tmp_path / "model_last.pt"
    ck.write_bytes(b"never read: the flags are checked first")
    for argv, says in ((["--num-envs", "256"], "--num-envs 256 with --resume"), (["--seed", "3"], "--seed 3 with --resume"),
                       (["--terrain", "curriculum"], "--terrain curriculum with --resume"),
                       (["--shadow-him"], "--shadow-him True with --resume")):
        assert main(["--resume", str(ck), "--out", str(tmp_path / "b"), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and "keeps its checkpoint's config" in err and "\n" not in err, err


def test_threads_with_resume_moves_the_run(tmp_path, capsys):
    """--threads with --resume was dropped; it is where the run runs, as --set torch_threads/env.nthread."""
    from pimd.train.runner import Runner

    assert main(["--robot", "h1", "--iterations", "1", "--num-envs", "4", "--quiet", "--out", str(tmp_path / "a")]) == 0
    assert main(["--resume", str(tmp_path / "a" / "model_last.pt"), "--threads", "1", "--iterations", "1", "--quiet",
                 "--out", str(tmp_path / "b")]) == 0
    r = Runner.resume(tmp_path / "b" / "model_last.pt", tmp_path / "c", log=False)
    try:
        assert r.cfg.torch_threads == 1 and r.cfg.env.nthread == 1
    finally:
        r.close()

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


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    from foreign_policies import unitree_teacher

    return unitree_teacher(tmp_path_factory.mktemp("teacher"))


def _with_contract(src, dst, edit):
    """`src` with its embedded contract JSON changed by `edit` (a dict -> None)."""
    import json

    import onnx

    from pimd.contract import ONNX_CONTRACT_KEY

    model = onnx.load(str(src))
    for p in model.metadata_props:
        if p.key == ONNX_CONTRACT_KEY:
            c = json.loads(p.value)
            edit(c)
            p.value = json.dumps(c)
    onnx.save(model, str(dst))
    return dst


def test_bad_teachers_are_one_line_before_any_work(tmp_path, capsys, teacher):
    def rename_held(c):
        c["held_joints"][0]["name"] = "left_wing_joint"

    def drop_held(c):
        c["held_joints"] = c["held_joints"][:-1]

    stranger = _with_contract(teacher, tmp_path / "stranger.onnx", rename_held)
    armless = _with_contract(teacher, tmp_path / "armless.onnx", drop_held)
    pt = teacher.with_suffix(".pt")
    for robot, argv, says in (
            ("h1", ["--teacher", str(tmp_path / "none.onnx")],
             f"--teacher {tmp_path / 'none.onnx'}: policy file not found"),
            ("gr1", ["--teacher", str(teacher)], "policy is for robot 'h1', config is 'gr1'"),
            ("h1", ["--teacher", str(stranger)], "policy joint 'left_wing_joint' is not a joint of h1"),
            ("h1", ["--teacher", str(armless)], "they differ in ['right_elbow_joint']"),
            ("h1", ["--teacher", str(pt)], "give the .onnx pimd-export wrote beside it"),
            ("h1", ["--teacher", str(teacher), "--teacher-beta0", "1.5"], "--teacher-beta0 1.5: needs a probability"),
            ("h1", ["--teacher", str(teacher), "--teacher-decay", "0"], "--teacher-decay 0: needs at least 1"),
            ("h1", ["--teacher", str(teacher), "--gains", "stand"], "the student takes the teacher's gains"),
            ("h1", ["--teacher-beta0", "0.5"], "--teacher-beta0/--teacher-decay need --teacher")):
        out = tmp_path / "run"
        assert main(["--robot", robot, "--iterations", "1", "--num-envs", "4", "--quiet", "--out", str(out),
                     *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("pimd-train: ") and says in err and "\n" not in err, err
        assert not out.exists()
    ck = tmp_path / "model_last.pt"
    ck.write_bytes(b"never read: the flags are checked first")
    assert main(["--resume", str(ck), "--out", str(tmp_path / "b"), "--teacher", str(teacher)]) == 2
    assert "keeps its checkpoint's config" in capsys.readouterr().err

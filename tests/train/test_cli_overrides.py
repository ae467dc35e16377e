"""pimd-train --set: any training-config field from the command line, typed and checked."""
import pytest
import torch

from pimd.errors import PimdError
from pimd.train.cli import main
from pimd.train.config import TrainConfig, with_overrides
from pimd.train.runner import Runner


def test_overrides_reach_nested_fields_with_their_types():
    cfg = with_overrides(TrainConfig(), ["ppo.init_std=0.2", "ppo.learning_rate=1e-4", "ppo.schedule=fixed",
                                         "env.randomization.friction=[0.5, 1.0]", "env.num_envs=32"])
    assert cfg.ppo.init_std == 0.2 and cfg.ppo.learning_rate == 1e-4 and cfg.ppo.schedule == "fixed"
    assert cfg.env.randomization.friction == (0.5, 1.0) and cfg.env.num_envs == 32
    assert cfg.ppo.clip == TrainConfig().ppo.clip  # the rest untouched


@pytest.mark.parametrize("item, names", [
    ("ppo.nope=1", "ppo.nope"),
    ("nosection.x=1", "nosection"),
    ("ppo.init_std=abc", "ppo.init_std"),
    ("ppo.schedule=sometimes", "ppo.schedule"),
    ("init_std", "init_std"),
    # values of the right type but no meaning: each failed deep in the first iteration with a traceback
    ("ppo.epochs=0", "'ppo.epochs': 0 is not an integer >= 1"),
    ("ppo.learning_rate=nan", "'ppo.learning_rate': nan is not a finite number > 0"),
    ("env.num_envs=-4", "'env.num_envs': -4 is not an integer >= 1"),
    ("env.randomization.friction=[1.0, 0.5]", "'env.randomization.friction': (1.0, 0.5) is not [low, high]"),
    ("env.reward_weights.feet_slip=.nan", "'env.reward_weights.feet_slip': nan is not a finite number"),
    ("ppo.gamma=1.5", "'ppo.gamma': 1.5 is not a number in (0, 1]"),
    ("ppo.minibatches=100000", "'ppo.minibatches': 100000 minibatches of a 1536-sample batch"),
    ("env.terrain=lava", "'env.terrain': value 'lava' is not one of ['flat', 'curriculum']"),
])
def test_bad_overrides_are_one_line_errors_naming_the_field(item, names, capsys, tmp_path):
    with pytest.raises(PimdError) as e:
        with_overrides(TrainConfig(), [item])
    assert names in str(e.value)
    assert main(["--robot", "gr1", "--out", str(tmp_path), "--set", item]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pimd-train:") and names in err and "\n" not in err
    assert not any(tmp_path.iterdir())  # nothing started


def test_resume_may_move_the_run_but_not_change_its_method(capsys, tmp_path):
    assert main(["--robot", "gr1", "--num-envs", "4", "--iterations", "1", "--out", str(tmp_path / "a"),
                 "--set", "ppo.steps_per_env=4", "--quiet"]) == 0
    ck = str(tmp_path / "a" / "model_last.pt")
    assert main(["--resume", ck, "--set", "ppo.clip=0.1", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert "'ppo.clip=0.1' with --resume" in err and "device, torch_threads" in err and "\n" not in err
    assert main(["--resume", ck, "--robot", "h1", "--out", str(tmp_path / "b")]) == 2  # once trained the GR-1 silently
    err = capsys.readouterr().err.strip()
    assert f"--robot h1: {ck} is a run of robot 'gr1'; a resumed run keeps its robot" in err and "\n" not in err
    assert main(["--resume", ck, "--set", "device=cpu", "--set", "torch_threads=1", "--iterations", "1",
                 "--out", str(tmp_path / "b"), "--quiet"]) == 0
    r = Runner.resume(tmp_path / "b" / "model_last.pt", tmp_path / "c", log=False)
    assert r.iteration == 2 and r.cfg.torch_threads == 1 and r.cfg.ppo.steps_per_env == 4
    r.close()


@pytest.mark.parametrize("device, says", [
    ("tpu", "device 'tpu': not a torch device"),
    ("meta", "device 'meta': pimd-train runs on 'cpu' or 'cuda[:N]'"),
    pytest.param("cuda", "device 'cuda': this torch (", marks=pytest.mark.skipif(
        torch.cuda.is_available(), reason="this machine has a CUDA GPU")),
])
def test_bad_training_device_is_a_one_line_error(device, says, capsys, tmp_path):
    assert main(["--robot", "gr1", "--num-envs", "4", "--out", str(tmp_path), "--set", f"device={device}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pimd-train:") and says in err and "\n" not in err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("argv, says", [
    (["--num-envs", "abc"], "argument --num-envs: invalid int value: 'abc'"),
    (["--robot", "atlas"], "argument --robot: invalid choice: 'atlas'"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_a_bad_flag_is_one_line_and_exit_2(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.startswith("pimd-train: ") and says in err and "\n" not in err


@pytest.mark.parametrize("argv, says", [
    (["--threads", "0"], "--threads 0: needs at least 1"),  # was torch's RuntimeError
    (["--time-limit", "nan"], "--time-limit nan: needs a finite number of minutes > 0"),  # was: no limit at all
    (["--save-interval", "-3"], "--save-interval -3: needs 0"),
])
def test_flags_out_of_range_are_refused_before_anything_starts(argv, says, capsys, tmp_path):
    assert main(["--robot", "gr1", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pimd-train: ") and says in err and "\n" not in err
    assert not any(tmp_path.iterdir())


def test_an_out_folder_that_cannot_be_made_is_refused(capsys, tmp_path):
    (tmp_path / "afile").write_text("x")
    for out, says in ((tmp_path / "afile", "is a file; give a folder"),
                      (tmp_path / "afile" / "run", "afile is a file, so the folder cannot be made")):
        assert main(["--robot", "gr1", "--num-envs", "4", "--iterations", "1", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"pimd-train: --out {out}: ") and says in err and "\n" not in err, err

"""pimd-train --set: any training-config field from the command line, typed and checked."""
import pytest
import torch

from pimd.errors import PimdError
from pimd.train.cli import main, with_overrides
from pimd.train.config import TrainConfig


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
])
def test_bad_overrides_are_one_line_errors_naming_the_field(item, names, capsys, tmp_path):
    with pytest.raises(PimdError, match=names.replace(".", r"\.")):
        with_overrides(TrainConfig(), [item])
    assert main(["--robot", "gr1", "--out", str(tmp_path), "--set", item]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pimd-train:") and names in err and "\n" not in err
    assert not any(tmp_path.iterdir())  # nothing started


def test_set_with_resume_is_refused(capsys, tmp_path):
    assert main(["--resume", str(tmp_path / "x.pt"), "--set", "ppo.clip=0.1", "--out", str(tmp_path / "o")]) == 2
    assert "--resume" in capsys.readouterr().err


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

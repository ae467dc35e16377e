"""Short real training runs: a checkpoint pimd-export accepts, exact resume, the CLI."""
import dataclasses

import numpy as np
import torch

from pimd.export.checkpoint import read_source
from pimd.export.pipeline import export_policy
from pimd.train.cli import main
from pimd.train.config import EnvConfig, PpoConfig, TrainConfig
from pimd.train.runner import Runner


def small(robot="h1", terrain="flat", **kw):
    return TrainConfig(robot=robot, seed=3, save_interval=0, action_curriculum_iters=4,
                       env=dataclasses.replace(EnvConfig(), num_envs=8, terrain=terrain, terrain_levels=2),
                       ppo=dataclasses.replace(PpoConfig(), steps_per_env=6), **kw)


def test_two_iterations_write_a_checkpoint_that_exports(tmp_path):
    r = Runner(small("gr1"), tmp_path / "run", log=False)
    path = r.learn(2)
    r.close()
    src = read_source(path)
    assert src.format == "pimd-checkpoint" and src.contract.kind == "pim" and src.contract.robot == "gr1"
    assert src.info["iter"] == 2
    assert set(src.state) >= {"std", "estimator.encoder.0.weight", "estimator.target.0.weight",
                              "estimator.proto.weight", "actor.0.weight", "critic.6.weight"}
    assert tuple(src.state["estimator.encoder.0.weight"].shape) == (128, 6 * 78 + 96)
    res = export_policy(path, tmp_path / "policy")
    assert res.report["passed"] and res.onnx_path.is_file()
    lines = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("iteration,wall_s,cpu_s,")
    cpu = [float(line.split(",")[2]) for line in lines[1:]]
    assert 0 < cpu[0] < cpu[1]


def test_resume_is_exact(tmp_path):
    a = Runner(small(estimator=dataclasses.replace(small().estimator, shadow_him=True)), tmp_path / "a", log=False)
    a.learn(2)
    b = Runner(small(estimator=dataclasses.replace(small().estimator, shadow_him=True)), tmp_path / "b", log=False)
    ck = b.learn(1)
    b.close()
    c = Runner.resume(ck, tmp_path / "b", log=False)
    c.learn(1)
    assert c.iteration == a.iteration == 2
    assert c.cpu > b.cpu > 0  # CPU time carries on from the checkpoint
    sa, sc = a.model.state_dict(), c.model.state_dict()
    for k in sa:
        assert torch.equal(sa[k], sc[k]), k
    for k, v in a.him.est.state_dict().items():
        assert torch.equal(v, c.him.est.state_dict()[k]), k
    assert np.array_equal(a.env.backend.get_state(), c.env.backend.get_state())
    assert a.last["mean_reward"] == c.last["mean_reward"] or np.isnan(a.last["mean_reward"])
    a.close()
    c.close()


def test_curriculum_run_and_cli(tmp_path, capsys):
    r = Runner(small("h1", "curriculum"), tmp_path / "cur", log=False)
    r.learn(1)
    assert 0.0 <= r.env.mean_level() <= 1.0
    r.close()
    assert main(["--robot", "h1", "--iterations", "1", "--num-envs", "4", "--out", str(tmp_path / "cli"),
                 "--save-interval", "0"]) == 0
    out = capsys.readouterr().out
    assert "samples/s" in out and "est loss" in out and "wrote" in out
    assert main(["--resume", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x")]) == 2
    assert "missing.pt" in capsys.readouterr().err
    from pimd.robot_config import configs_dir

    policy = configs_dir() / "policies" / "h1_stand.pt"  # an exported policy, not a run: say so, in one line
    assert main(["--resume", str(policy), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"pimd-train: {policy}: an exported TorchScript policy, not a pimd-train checkpoint: resume from " \
        "a run's model_*.pt"


def test_every_tensor_of_an_iteration_is_made_on_the_training_device(tmp_path):
    """A GPU run needs each tensor made on the training device. With torch's default device set to 'meta',
    a tensor made without naming its device is a meta tensor, and mixing it in raises or garbles the numbers:
    an iteration (collection, PPO, the estimator and shadow HIM updates) and a checkpoint run inside it must
    give what they give without it."""
    cfg = small("gr1", estimator=dataclasses.replace(small().estimator, shadow_him=True))
    a = Runner(cfg, tmp_path / "a", log=False)
    want = a.iterate()
    b = Runner(cfg, tmp_path / "b", log=False)  # seeds torch again, as a did
    with torch.device("meta"):
        got = b.iterate()
        b.save(tmp_path / "b" / "ck.pt")
    for key in ("surrogate", "value", "sym_policy", "estimator_vel_loss", "estimator_swap_loss", "him_vel_loss"):
        assert np.isfinite(got[key]) and got[key] == want[key], key
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert read_source(tmp_path / "b" / "ck.pt").info["iter"] == 1
    a.close()
    b.close()

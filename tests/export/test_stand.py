import json

import numpy as np
import onnx
import pytest

from pimd.export.cli import main
from pimd.export.pipeline import stand_contract
from pimd.robot_config import configs_dir, load_robot_config
from pimd.runtime import load_policy


def _check_stand(stem, robot: str) -> None:
    cfg = load_robot_config(robot)
    want = stand_contract(cfg)
    assert want.kind == "stand" and want.heights is None and want.input_names == ("obs_history",)
    assert want.kp == tuple(cfg.stand.kp[j] for j in cfg.policy.joints)
    graph = onnx.load(str(stem.with_suffix(".onnx"))).graph
    assert [i.name for i in graph.input] == ["obs_history"]
    rng = np.random.default_rng(0)
    for suffix in (".onnx", ".pt"):
        policy = load_policy(stem.with_suffix(suffix))
        assert policy.contract == want
        policy.contract.check_against(cfg, str(stem))
        for obs in (rng.uniform(-5, 5, want.obs_history_dim), np.full(want.obs_history_dim, np.nan)):
            a = policy.act(obs.astype(np.float32))
            assert a.shape == (want.n_actions,) and not a.any()
    assert json.loads(stem.with_suffix(".parity.json").read_text())["passed"]


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_stand_export(kit, robot):
    assert main(["--stand", "--robot", robot, "-o", str(kit.tmp / "stand"), "--check", "2"]) == 0
    _check_stand(kit.tmp / "stand", robot)


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_bundled_stand_policies_match_the_robot_configs(robot):
    """Regenerate with: pimd-export --stand --robot ROBOT -o config/policies/ROBOT_stand"""
    _check_stand(configs_dir() / "policies" / f"{robot}_stand", robot)

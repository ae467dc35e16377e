"""pimd-export --from: unitree_rl_gym's recurrent TorchScript with its deploy yaml, and a TorchScript
module with a policy description (Fourier's form), on synthetic modules of those forms."""
import json

import numpy as np
import pytest
import torch

from foreign_policies import DEPLOY_MUJOCO, DEPLOY_REAL, FOURIER_DESCRIPTION, FourierFormMLP, UnitreeFormLSTM, scripted
from pimd.contract import PolicyContract
from pimd.export.cli import main
from pimd.export.pipeline import SEQUENCE_STEPS
from pimd.runtime import load_policy

H1_MOTOR_LEGS = ["left_hip_yaw_joint", "left_hip_roll_joint", "left_hip_pitch_joint", "left_knee_joint",
                 "left_ankle_joint", "right_hip_yaw_joint", "right_hip_roll_joint", "right_hip_pitch_joint",
                 "right_knee_joint", "right_ankle_joint"]


@pytest.fixture
def unitree(tmp_path):
    pt = scripted(UnitreeFormLSTM(), tmp_path / "motion.pt")
    real = tmp_path / "deploy_real.yaml"
    real.write_text(DEPLOY_REAL)
    mj = tmp_path / "deploy_mujoco.yaml"
    mj.write_text(DEPLOY_MUJOCO)
    return pt, real, mj


def export(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_deploy_real_import_maps_motors_holds_the_rest_and_proves_the_sequence(unitree, tmp_path, capsys):
    pt, real, _ = unitree
    code, out, err = export(["--from", "unitree-rl-gym", pt, "--deploy-config", real, "--robot", "h1",
                             "-o", tmp_path / "walk"], capsys)
    assert code == 0, err
    report = json.loads((tmp_path / "walk.parity.json").read_text())
    assert report["passed"] and report["max_abs_diff"]["onnx"] <= 1e-5
    assert len(report["sources"]) == 8 and all(s["samples"] == SEQUENCE_STEPS >= 200 for s in report["sources"].values())
    c = load_policy(tmp_path / "walk.onnx").contract
    assert c.kind == "imported" and list(c.joint_names) == H1_MOTOR_LEGS  # motor slots 7, 3, 4, 5, 10, 8, 0, 1, 2, 11
    assert (c.recurrent.kind, c.recurrent.layers, c.recurrent.size) == ("lstm", 1, 64)
    assert c.gait_period == 0.8 and c.input_names == ("obs_history", "h_in", "c_in")
    assert [t.name for t in c.obs_terms] == ["base_ang_vel", "projected_gravity", "commands", "joint_pos", "joint_vel",
                                             "last_action", "gait_clock"]
    assert [t.scale for t in c.obs_terms][:5] == [(0.25,), (1.0,), (2.0, 2.0, 0.25), (1.0,), (0.05,)]
    held = {h.name: (h.target, h.kp, h.kd) for h in c.held_joints}
    assert held["torso_joint"] == (0.0, 300.0, 3.0) and held["left_shoulder_roll_joint"] == (0.1, 100.0, 2.0)
    assert held["right_elbow_joint"] == (0.0, 50.0, 2.0) and len(held) == 9
    assert c.action_scale == (0.25,) * 10 and c.obs_clip == float("inf")


def test_both_artifacts_carry_the_state_like_the_original(unitree, tmp_path, capsys):
    pt, real, _ = unitree
    assert export(["--from", "unitree-rl-gym", pt, "--deploy-config", real, "--robot", "h1", "-o", tmp_path / "w",
                   "--check", "1"], capsys)[0] == 0
    original = torch.jit.load(str(pt))
    original.reset_memory()
    onnx, ts = load_policy(tmp_path / "w.onnx"), load_policy(tmp_path / "w.pt")
    rng = np.random.default_rng(3)
    seq = rng.uniform(-1, 1, (40, 41)).astype(np.float32)
    want = np.stack([original(torch.from_numpy(x[None]))[0].detach().numpy() for x in seq])
    for policy in (onnx, ts):
        got = np.stack([policy.act(x) for x in seq])
        assert np.abs(got - want).max() < 1e-5
        assert np.abs(got[1] - got[0]).max() > 1e-3 or np.abs(seq[1] - seq[0]).max() == 0  # the state matters
        policy.reset()  # zero state: the first step again
        assert np.abs(policy.act(seq[0]) - want[0]).max() < 1e-5
        same = [policy.act(seq[0]) for _ in range(2)]
        assert np.abs(same[0] - same[1]).max() > 1e-4  # the same input twice: the state moved on


def test_deploy_mujoco_import_uses_the_mjcf_order_and_holds_with_config_gains(unitree, tmp_path, capsys):
    pt, _, mj = unitree
    code, out, err = export(["--from", "unitree-rl-gym", pt, "--deploy-config", mj, "--robot", "h1",
                             "-o", tmp_path / "m", "--gait-period", "0.6", "--check", "2"], capsys)
    assert code == 0, err
    assert "note: held at the h1 config's default pose with its policy gains" in out and "torso_joint" in out
    c = load_policy(tmp_path / "m.pt").contract
    assert list(c.joint_names) == H1_MOTOR_LEGS and c.gait_period == 0.6 and c.decimation == 10
    assert {h.name for h in c.held_joints} >= {"torso_joint", "left_elbow_joint"}


@pytest.mark.parametrize("edit, says", [
    (lambda y: y.replace("num_obs: 41", "num_obs: 40"), "field 'num_obs': 40, but Unitree's observation for 10"),
    (lambda y: y.replace("[7, 3, 4, 5, 10, 8, 0, 1, 2, 11]", "[7, 3, 4, 5, 9, 8, 0, 1, 2, 11]"),
     "field 'leg_joint2motor_idx': motor index 9 is not a joint of h1"),
    (lambda y: y.replace("kps: [150, 150, 150, 200, 40,  150", "kps: [150, 150, 200, 40,  150"),
     "field 'kps' has 9 values, num_actions is 10"),
    (lambda y: y.replace("arm_waist_kds: [3, 2, 2, 2, 2, 2, 2, 2, 2]", "arm_waist_kds: [3, 2]"),
     "field 'arm_waist_kds' has 2 values for 9 arm_waist_joint2motor_idx motors"),
    (lambda y: y.replace("control_dt: 0.02", "control_dt: 0.01"), "the policy period is 0.01 s"),
    (lambda y: y + "nonsense_key: 1\n", "field 'nonsense_key': unknown key"),
])
def test_a_deploy_yaml_that_disagrees_is_one_line(unitree, tmp_path, capsys, edit, says):
    pt, real, _ = unitree
    bad = tmp_path / "bad.yaml"
    bad.write_text(edit(DEPLOY_REAL))
    code, out, err = export(["--from", "unitree-rl-gym", pt, "--deploy-config", bad, "--robot", "h1",
                             "-o", tmp_path / "o", "--check", "1"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and says in err and str(bad) in err, err
    assert not (tmp_path / "o.onnx").exists()


def test_a_module_that_is_not_what_the_yaml_says_is_one_line(tmp_path, capsys):
    yaml = tmp_path / "d.yaml"
    yaml.write_text(DEPLOY_REAL)
    wide = scripted(UnitreeFormLSTM(n_obs=47), tmp_path / "wide.pt")
    code, _, err = export(["--from", "unitree-rl-gym", wide, "--deploy-config", yaml, "--robot", "h1", "-o",
                           tmp_path / "o"], capsys)
    assert code == 2 and "wide.pt: the module does not take 41 observations" in err and "num_obs 41" in err
    few = scripted(UnitreeFormLSTM(n_actions=12), tmp_path / "few.pt")
    code, _, err = export(["--from", "unitree-rl-gym", few, "--deploy-config", yaml, "--robot", "h1", "-o",
                           tmp_path / "o"], capsys)
    assert code == 2 and "gives (1, 12) for one observation" in err and "needs (1, 10)" in err


@pytest.mark.parametrize("args, says", [
    (["--from", "unitree-rl-gym", "M", "--robot", "h1"], "--from unitree-rl-gym needs --deploy-config FILE"),
    (["--from", "unitree-rl-gym", "M", "--deploy-config", "D"], "--from unitree-rl-gym needs --robot"),
    (["--from", "torchscript", "M", "--robot", "h1", "--deploy-config", "D", "--describe", "E"],
     "--deploy-config D: means nothing with --from torchscript"),
    (["M", "--deploy-config", "D"], "--deploy-config D: means nothing without --from"),
    (["M", "--gait-period", "0.8"], "--gait-period 0.8: means nothing without --from"),
    (["--from", "unitree-rl-gym", "M", "--robot", "h1", "--deploy-config", "D", "--contract", "C"],
     "--contract C: means nothing with --from"),
    (["--from", "unitree-rl-gym", "M", "--robot", "h1", "--deploy-config", "D", "--gait-period", "-1"],
     "--gait-period -1.0: needs a period in seconds above 0"),
])
def test_import_flags_that_mean_nothing_are_refused(capsys, args, says):
    code, _, err = export(args, capsys)
    assert code == 2 and says in err and len(err.strip().splitlines()) == 1, err


def test_described_torchscript_import_and_its_action_bounds(tmp_path, capsys):
    pt = scripted(FourierFormMLP(), tmp_path / "walk.pt")
    desc = tmp_path / "walk.yaml"
    desc.write_text(FOURIER_DESCRIPTION)
    code, out, err = export(["--from", "torchscript", pt, "--describe", desc, "--robot", "gr1", "-o", tmp_path / "g"],
                            capsys)
    assert code == 0, err
    assert "waist_yaw" in out and "note: held at the gr1 config's default pose" in out
    report = json.loads((tmp_path / "g.parity.json").read_text())
    assert report["passed"] and report["sources"]["random"]["samples"] > 8
    c = load_policy(tmp_path / "g.onnx").contract
    assert c.recurrent is None and c.one_step_dim == 39 and c.decimation == 20 and c.gait_period is None
    low, high = c.action_bounds()
    assert low[3] == -0.44 and high[3] == 2.27 and high[5] == 0.44
    from pimd.observation import ActionMap
    from pimd.robot_config import load_robot_config

    actions = ActionMap(c, load_robot_config("gr1"))
    assert actions.targets(np.full(10, -5.0, dtype=np.float32))[3] == pytest.approx(0.5236 - 0.44)  # its bound
    assert actions.targets(np.full(10, 5.0, dtype=np.float32))[3] == pytest.approx(1.92 - 0.02)  # the soft limit


@pytest.mark.parametrize("edit, says", [
    (lambda d: d.replace("l_hip_roll, l_hip_yaw", "l_hip_swing, l_hip_yaw"), "joint 'l_hip_swing' is not a joint of gr1"),
    (lambda d: d.replace("{name: base_ang_vel}", "{name: base_lin_vel}"),
     "field 'observation.terms[0].name': 'base_lin_vel' is not an observation term pimd supplies"),
    (lambda d: d.replace("kp: [57.0, 43.0,", "kp: [43.0,"), "field 'kp': 9 values for 10 joints"),
    (lambda d: d.replace("robot: gr1", "robot: h1"), "the description is for robot 'h1', not 'gr1'"),
])
def test_a_bad_description_is_one_line(tmp_path, capsys, edit, says):
    pt = scripted(FourierFormMLP(), tmp_path / "walk.pt")
    desc = tmp_path / "walk.yaml"
    desc.write_text(edit(FOURIER_DESCRIPTION))
    code, _, err = export(["--from", "torchscript", pt, "--describe", desc, "--robot", "gr1", "-o", tmp_path / "g",
                           "--check", "1"], capsys)
    assert code == 2 and says in err and len(err.strip().splitlines()) == 1, err


def test_the_shipped_fourier_description_loads_against_both_variants():
    from pathlib import Path

    from pimd.export.description import load_description
    from pimd.robot_config import load_robot_config

    desc = load_description(Path(__file__).parents[2] / "docs" / "examples" / "fourier_gr1_walk.yaml")
    for variant in ("T1", "T2"):
        c, _ = desc.contract(load_robot_config("gr1", variant=variant), "fourier_gr1_walk.yaml")
        assert c.one_step_dim == 39 and c.n_actions == 10 and len(c.held_joints) == 2 + 3 + 8


def test_a_version_1_contract_still_loads(unitree):
    from pimd.robot_config import load_robot_config
    from pimd.typed_config import to_dict

    data = to_dict(PolicyContract.for_robot(load_robot_config("h1")))
    for key in ("gait_period", "recurrent", "held_joints", "action_lower", "action_upper"):
        del data[key]
    data["version"] = 1
    c = PolicyContract.from_json(json.dumps(data), "old.onnx")
    assert c.version == 1 and c.recurrent is None and c.held_joints == () and c.gait_period is None

"""`pimd-export --from mjlab`: a synthetic mjlab-style ONNX (an MLP with rsl_rl's normaliser inside,
opset 18, batch fixed at 1, mjlab's metadata encoding) for H1, imported by joint name; the refusals;
the artifact run by the daemon."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from torch import nn

from pimd.contract import ONNX_CONTRACT_KEY
from pimd.export.cli import main
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy

H1 = load_robot_config("h1")
LEGS = ("left_hip_yaw_joint", "left_hip_roll_joint", "left_hip_pitch_joint", "left_knee_joint", "left_ankle_joint",
        "right_hip_yaw_joint", "right_hip_roll_joint", "right_hip_pitch_joint", "right_knee_joint", "right_ankle_joint")
TERMS = ["base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "actions", "command"]


def mjlab_csv(values) -> str:
    """mjlab's list encoding: numbers (booleans, ints too) with 3 decimals, strings as they are, a
    nested list joined by ';'."""
    def one(x):
        return f"{x:.3f}" if isinstance(x, (int, float)) else str(x)
    return ",".join(";".join(one(v) for v in x) if isinstance(x, (list, tuple)) else one(x) for x in values)


class Actor(nn.Module):
    """rsl_rl's exported actor: EmpiricalNormalization ((x - mean) / (std + 0.01)), then an ELU MLP."""

    def __init__(self, n_obs: int, n_act: int, seed: int):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("mean", torch.randn(n_obs, generator=g) * 0.1)
        self.register_buffer("std", torch.rand(n_obs, generator=g) + 0.5)
        self.mlp = nn.Sequential(nn.Linear(n_obs, 32), nn.ELU(), nn.Linear(32, 32), nn.ELU(), nn.Linear(32, n_act))
        with torch.no_grad():  # small actions: the daemon's walk stays near the default pose
            self.mlp[-1].weight.mul_(0.01)
            self.mlp[-1].bias.zero_()

    def forward(self, obs):
        return self.mlp((obs - self.mean) / (self.std + 0.01))


def joints_shuffled(joints=None) -> list[str]:
    """The policy joints in an order that is neither H1's config order nor its motor order."""
    joints = list(H1.policy.joints if joints is None else joints)
    return joints[1::2] + joints[0::2]


def metadata(joints: list[str], robot=H1, **changes) -> dict:
    n = len(joints)
    meta = {
        "run_path": "local",
        "joint_names": joints,
        "joint_stiffness": [100.0 + 5 * i for i in range(n)],
        "joint_damping": [1.0 + 0.25 * i for i in range(n)],
        # the config's defaults plus a distinct offset per joint, so a by-index mix-up shows
        "default_joint_pos": [robot.default_pose.get(j, 0.0) + 0.002 * (i + 1) for i, j in enumerate(joints)],
        "command_names": ["twist"],
        "observation_names": TERMS,
        "observation_terms_scale": [0.25, 1.0, 1.0, 0.05, 1.0, 1.0],
        "observation_terms_clip": [[-math.inf, math.inf]] * 6,
        "observation_terms_history_length": [0] * 6,
        "observation_terms_flatten_history_dim": [True] * 6,
        "action_scale": 0.25,
    }
    meta.update(changes)
    return meta


def make_mjlab_onnx(path: Path, joints: list[str], n_obs: int | None = None, seed: int = 0, robot=H1,
                    **changes) -> Path:
    """What mjlab's runner writes: torch.onnx.export at opset 18, no dynamic axes, then its metadata
    (a key changed to None: left out)."""
    n = len(joints)
    n_obs = 9 + 3 * n if n_obs is None else n_obs
    actor = Actor(n_obs, n, seed).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript-based exporter, as mjlab uses it
        torch.onnx.export(actor, (torch.zeros(1, n_obs),), str(path), export_params=True, opset_version=18,
                          input_names=["obs"], output_names=["actions"], dynamic_axes={}, dynamo=False)
    model = onnx.load(str(path))
    for k, v in metadata(joints, robot, **changes).items():
        if v is None:
            continue
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=mjlab_csv(v) if isinstance(v, list)
                                                                 else str(v)))
    onnx.save(model, str(path))
    return path


def export(*args: str) -> int:
    return main(["--from", "mjlab", *args])


def test_the_import_maps_by_name_and_the_artifact_is_the_graph(tmp_path, capsys):
    joints = joints_shuffled()
    assert joints != list(H1.policy.joints)
    src = make_mjlab_onnx(tmp_path / "policy.onnx", joints)
    one_step = 9 + 3 * len(joints)
    recorded = np.random.default_rng(3).uniform(-1, 1, (20, one_step)).astype(np.float32)
    np.savez(tmp_path / "rec.npz", obs_history=recorded)
    assert export(str(src), "--robot", "h1", "-o", str(tmp_path / "out"), "--recorded", str(tmp_path / "rec.npz")) == 0
    printed = capsys.readouterr().out
    assert "PASS" in printed and "ONNX only" in printed and not (tmp_path / "out.pt").exists()

    policy = load_policy(tmp_path / "out.onnx")
    c = policy.contract
    assert c.kind == "imported" and c.robot == "h1" and c.joint_names == tuple(joints) and c.held_joints == ()
    assert [(t.name, t.dim, t.scale) for t in c.obs_terms] == [
        ("base_ang_vel", 3, (0.25,)), ("projected_gravity", 3, (1.0,)), ("joint_pos", 19, (1.0,)),
        ("joint_vel", 19, (0.05,)), ("last_action", 19, (1.0,)), ("commands", 3, (1.0,))]
    assert c.obs_clip == math.inf and c.history_length == 1 and c.dt == 0.02 and c.action_scale == (0.25,) * 19
    assert c.action_clip == math.inf and c.recurrent is None and c.gait_period is None
    # by name: each joint's default, kp, kd are the ones the metadata gives that joint
    by_name = {j: i for i, j in enumerate(c.joint_names)}
    for i, j in enumerate(joints):
        k = by_name[j]
        assert c.default_joint_pos[k] == pytest.approx(round(H1.default_pose[j] + 0.002 * (i + 1), 3), abs=1e-12)
        assert (c.kp[k], c.kd[k]) == (100.0 + 5 * i, 1.0 + 0.25 * i)

    # the graph itself, under pimd's names, with both metadata
    model = onnx.load(str(tmp_path / "out.onnx"))
    meta = {p.key: p.value for p in model.metadata_props}
    original = {p.key: p.value for p in onnx.load(str(src)).metadata_props}
    assert {k: meta[k] for k in original} == original and ONNX_CONTRACT_KEY in meta
    assert [i.name for i in model.graph.input] == ["obs_history"] and [o.name for o in model.graph.output] == ["actions"]
    ref = ort.InferenceSession(str(src), providers=["CPUExecutionProvider"])
    for obs in recorded[:5]:
        want = ref.run(["actions"], {"obs": obs[None]})[0][0]
        assert np.array_equal(policy.act(obs), want)

    report = json.loads((tmp_path / "out.parity.json").read_text())
    assert report["passed"] and report["contract_in_onnx"] and "contract_in_torchscript" not in report
    assert report["sources"]["random"]["samples"] == 8 * 16 and report["sources"]["recorded"]["samples"] == 20
    assert report["max_abs_diff"] == {"onnx": 0.0}


def test_per_joint_action_scale_and_a_subset_of_joints(tmp_path, capsys):
    """A legs-only policy: the config's other policy joints are held at its default pose and gains."""
    joints = joints_shuffled(LEGS)
    scale = [0.1 + 0.02 * i for i in range(len(joints))]
    src = make_mjlab_onnx(tmp_path / "legs.onnx", joints, action_scale=scale)
    assert export(str(src), "--robot", "h1", "-o", str(tmp_path / "legs_out")) == 0
    assert "held at the h1 config's default pose" in capsys.readouterr().out
    c = load_policy(tmp_path / "legs_out.onnx").contract
    assert c.joint_names == tuple(joints) and c.action_scale == pytest.approx(tuple(round(s, 3) for s in scale))
    held = {h.name: h for h in c.held_joints}
    assert set(held) == set(H1.policy.joints) - set(LEGS)
    assert all((h.target, h.kp, h.kd) == (H1.default_pose[j], H1.policy.kp[j], H1.policy.kd[j]) for j, h in held.items())


def test_gr1_by_its_own_joint_names(tmp_path):
    gr1 = load_robot_config("gr1")
    joints = [j for j in gr1.policy.joints if "ankle_roll" not in j and not j.startswith("waist")][::-1]
    src = make_mjlab_onnx(tmp_path / "gr1.onnx", joints, robot=gr1)
    assert export(str(src), "--robot", "gr1", "-o", str(tmp_path / "gr1_out")) == 0
    c = load_policy(tmp_path / "gr1_out.onnx").contract
    assert c.robot == "gr1" and c.joint_names == tuple(joints)
    assert {h.name for h in c.held_joints} == {"l_ankle_roll", "r_ankle_roll", "waist_yaw", "waist_pitch", "waist_roll"}
    assert export(str(src), "--robot", "h1", "-o", str(tmp_path / "h1_out")) == 2  # its joints are not H1's


def test_one_clip_for_every_scaled_value_is_the_contracts(tmp_path):
    """clip then scale (mjlab) is scale then clip (pimd) where clip x scale is one bound: 100 here."""
    src = make_mjlab_onnx(tmp_path / "clipped.onnx", joints_shuffled(),
                          observation_terms_clip=[[-400, 400], [-100, 100], [-100, 100], [-2000, 2000], [-100, 100],
                                                  [-100, 100]])
    assert export(str(src), "--robot", "h1", "-o", str(tmp_path / "clipped_out")) == 0
    assert load_policy(tmp_path / "clipped_out.onnx").contract.obs_clip == 100.0


def _with_term(name: str) -> dict:
    return dict(observation_names=[name, *TERMS], observation_terms_scale=[1.0] + [0.25, 1.0, 1.0, 0.05, 1.0, 1.0],
                observation_terms_clip=[[-math.inf, math.inf]] * 7, observation_terms_history_length=[0] * 7,
                observation_terms_flatten_history_dim=[True] * 7)


@pytest.mark.parametrize("case, changes, joints, n_obs, says", [
    ("base_lin_vel", _with_term("base_lin_vel"), None, 12 + 57, "observation term 'base_lin_vel': pimd has no "
     "linear velocity estimate"),
    ("unknown term", _with_term("foot_contact"), None, 11 + 57, "observation term 'foot_contact' is not one pimd "
     "supplies"),
    ("missing joint", {}, [*H1.policy.joints[:-1], "left_wrist_joint"], None, "joint 'left_wrist_joint' is not a "
     "joint of h1"),
    ("not a number", {"joint_stiffness": ["100.0"] * 18 + ["stiff"]}, None, None, "metadata 'joint_stiffness' entry "
     "18 'stiff' is not a number"),
    ("too few gains", {"joint_damping": [1.0] * 18}, None, None, "metadata 'joint_damping' has 18 values for 19 "
     "joint_names"),
    ("missing key", {"observation_terms_clip": None}, None, None, "no mjlab metadata 'observation_terms_clip'"),
    ("history", {"observation_terms_history_length": [0, 0, 3, 3, 0, 0]}, None, None,
     "observation_terms_history_length: joint_pos (3), joint_vel (3): mjlab stacks"),
    ("per-term clip", {"observation_terms_clip": [[-math.inf, math.inf]] * 3 + [[-5, 5]] + [[-math.inf, math.inf]] * 2},
     None, None, "has one obs_clip, it cannot express this"),
    ("asymmetric clip", {"observation_terms_clip": [[-1, 2]] * 6}, None, None, "term 'base_ang_vel' clips to [-1, 2]"),
    ("command", {"command_names": ["motion"]}, None, None, "pimd supplies the velocity command"),
    ("graph size", {}, None, 80, "input 'obs' takes 80 values"),
    ("scale size", {"observation_terms_scale": [[0.25, 0.25], 1.0, 1.0, 0.05, 1.0, 1.0]}, None, None,
     "'observation_terms_scale' of term 'base_ang_vel' has 2 values for a term of 3"),
])
def test_refusals_are_one_line_and_exit_2(tmp_path, capsys, case, changes, joints, n_obs, says):
    joints = joints_shuffled() if joints is None else list(joints)
    src = make_mjlab_onnx(tmp_path / "bad.onnx", joints, n_obs=n_obs, **changes)
    assert export(str(src), "--robot", "h1", "-o", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and err.startswith("pimd-export: "), err
    assert not (tmp_path / "out.onnx").exists()


def test_not_an_onnx_file_and_flags_that_mean_nothing(tmp_path, capsys):
    bad = tmp_path / "policy.onnx"
    bad.write_bytes(b"not onnx")
    assert export(str(bad), "--robot", "h1") == 2
    assert "not a loadable ONNX model" in capsys.readouterr().err
    src = make_mjlab_onnx(tmp_path / "ok.onnx", joints_shuffled())
    for flag in (["--gait-period", "0.8"], ["--describe", "x.yaml"], ["--contract", "c.yaml"]):
        assert export(str(src), "--robot", "h1", *flag) == 2
        assert "means nothing with --from mjlab" in capsys.readouterr().err
    assert export(str(src)) == 2
    assert "needs --robot" in capsys.readouterr().err


@pytest.mark.timeout(240)
def test_the_daemon_walks_the_imported_policy(tmp_path):
    src = make_mjlab_onnx(tmp_path / "policy.onnx", joints_shuffled())
    assert export(str(src), "--robot", "h1", "-o", str(tmp_path / "walk")) == 0
    run = subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", "h1", "--emulate", "--policy",
                          str(tmp_path / "walk.onnx"), "--duration", "8", "--json"],
                         capture_output=True, text=True, timeout=200)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["policy_kind"] == "imported" and out["backend"] == "onnx"
    assert "walk" in [m["mode"] for m in out["modes"]], out["modes"]

"""The contract refuses policies that do not fit the robot, naming the mismatch."""
import dataclasses
import json

import numpy as np
import pytest

from pimd.contract import HeightGrid, PolicyContract
from pimd.errors import ContractError, PimdError
from pimd.heights import HeightEncoder
from pimd.robot_config import load_robot_config


@pytest.fixture(scope="module")
def robots():
    return load_robot_config("h1"), load_robot_config("gr1")


def test_default_contract_dimensions(robots):
    h1, gr1 = robots
    c = PolicyContract.for_robot(h1)
    assert (c.one_step_dim, c.obs_history_dim, c.n_heights) == (66, 396, 96)
    c = PolicyContract.for_robot(gr1)
    assert (c.one_step_dim, c.obs_history_dim) == (78, 468)
    assert PolicyContract.for_robot(gr1, "him").input_names == ("obs_history",)


def test_json_round_trip(robots):
    c = PolicyContract.for_robot(robots[1])
    assert PolicyContract.from_json(c.to_json(), "x") == c


def test_height_grid_points():
    g = HeightGrid(nx=12, ny=8, length_x=1.2, length_y=0.8, offset=-1.0, scale=1.0, clip=1.0)
    p = g.points()
    assert p.shape == (96, 2)
    assert p[:, 0].min() == pytest.approx(-0.55) and p[:, 0].max() == pytest.approx(0.55)
    assert p[:, 1].min() == pytest.approx(-0.35) and p[:, 1].max() == pytest.approx(0.35)
    assert tuple(p[1]) == pytest.approx((-0.55, -0.25))  # x-major: y varies fastest
    # terrain 1.0 m below a base at 1.0 m: z - base - offset = 0
    assert g.encode([0.0, 0.15, -3.0], 1.0).tolist() == pytest.approx([0.0, 0.15, -1.0])



def test_himloco_height_convention_is_expressible(robots):
    """legged_gym/HIMLoco sample clip(base_z - 0.5 - h, -1, 1) * 5 (base minus terrain) on a lattice
    x -0.8..0.8 (17) by y -0.5..0.5 (11), x-major: offset -0.5 and scale -5 on a 1.7 x 1.1 m grid
    give exactly that, in the contract and in the daemon's compiled encoder."""
    d = json.loads(PolicyContract.for_robot(robots[0], "pim").to_json())
    d["heights"].update(nx=17, ny=11, length_x=1.7, length_y=1.1, offset=-0.5, scale=-5.0, clip=1.0)
    g = PolicyContract.from_json(json.dumps(d), "himloco.onnx").heights
    xs, ys = np.meshgrid(np.linspace(-0.8, 0.8, 17), np.linspace(-0.5, 0.5, 11), indexing="ij")  # torch.meshgrid(x, y)
    assert np.allclose(g.points(), np.stack([xs.ravel(), ys.ravel()], axis=1), atol=1e-9)
    terrain = np.linspace(-1.0, 1.5, g.size)
    base_z = 0.98
    legged_gym = (np.clip(base_z - 0.5 - terrain, -1.0, 1.0) * 5.0).astype(np.float32)
    assert np.array_equal(g.encode(terrain, base_z), legged_gym)
    assert np.array_equal(HeightEncoder(g)(terrain, base_z), legged_gym)
    d["heights"]["scale"] = 0.0  # every height 0: no terrain
    with pytest.raises(PimdError, match="field 'heights.scale': 0.0 is not a finite number != 0"):
        PolicyContract.from_json(json.dumps(d), "himloco.onnx")

def test_wrong_robot(robots):
    h1, gr1 = robots
    with pytest.raises(ContractError, match="policy is for robot 'gr1', config is 'h1'"):
        PolicyContract.for_robot(gr1).check_against(h1, "p.onnx")


def test_wrong_joints(robots):
    h1, _ = robots
    c = PolicyContract.for_robot(h1)
    c2 = dataclasses.replace(c, joint_names=c.joint_names[:-1] + ("left_wrist_joint",))
    with pytest.raises(ContractError, match="policy joint 'left_wrist_joint' is not a joint of h1"):
        c2.check_against(h1, "p.onnx")
    n = 10
    c3 = dataclasses.replace(c, joint_names=c.joint_names[:n], default_joint_pos=c.default_joint_pos[:n])
    with pytest.raises(ContractError, match="policy drives 10 joints, config policy.joints has 19"):
        c3.check_against(h1, "p.onnx")


def test_joint_order_may_differ(robots):
    h1, _ = robots
    c = PolicyContract.for_robot(h1)
    rev = dataclasses.replace(c, joint_names=c.joint_names[::-1], default_joint_pos=c.default_joint_pos[::-1])
    rev.check_against(h1, "p.onnx")


def test_wrong_height_grid(robots):
    h1, _ = robots
    c = PolicyContract.for_robot(h1)
    c2 = dataclasses.replace(c, heights=dataclasses.replace(c.heights, nx=17, ny=11))
    with pytest.raises(ContractError, match="height grid 17x11 does not match the config's 12x8"):
        c2.check_against(h1, "p.onnx")


def test_malformed_contract_json(robots):
    with pytest.raises(PimdError, match="not valid JSON"):
        PolicyContract.from_json("{", "p.onnx")
    bad = PolicyContract.for_robot(robots[0]).to_json().replace('"joint_pos","dim":19', '"joint_pos","dim":18')
    with pytest.raises(ContractError, match="obs term 'joint_pos' has dim 18, expected 19"):
        PolicyContract.from_json(bad, "p.onnx")


@pytest.mark.parametrize("edit, says", [
    (lambda d: d["kp"].__setitem__(3, -40.0), "contract field 'kp' of joint 'left_knee_joint': -40.0 is not a finite number > 0"),
    (lambda d: d["kd"].__setitem__(0, float("nan")), "contract field 'kd' of joint 'left_hip_yaw_joint': nan is not"),
    (lambda d: d["action_scale"].__setitem__(1, 0.0), "contract field 'action_scale' of joint 'left_hip_roll_joint'"),
    (lambda d: d["default_joint_pos"].__setitem__(2, float("inf")), "'default_joint_pos' of joint 'left_hip_pitch_joint'"),
    (lambda d: d.__setitem__("action_clip", -1.0), "contract field 'action_clip': -1.0 is not a number > 0"),
    (lambda d: d["obs_terms"][0].__setitem__("scale", [float("nan")]), "has a scale that is not finite"),
    (lambda d: d.__setitem__("dt", float("nan")), "history_length/decimation/dt must be positive"),
    (lambda d: d["heights"].__setitem__("nx", 0), "field 'heights.nx': 0 is not an integer >= 1"),
    # the observer fills each term once: a repeated joint_pos instead of joint_vel was exported, then a KeyError
    (lambda d: d["obs_terms"].__setitem__(4, dict(d["obs_terms"][3])),
     "must name each of commands, base_ang_vel, projected_gravity, joint_pos, joint_vel, last_action once: "
     "repeated joint_pos; missing joint_vel"),
    (lambda d: d["obs_terms"].pop(0), "missing commands"),
])
def test_gains_and_scales_without_meaning_are_refused(robots, edit, says):
    """These go to the motors and the observation: a policy carrying them must not load."""
    d = json.loads(PolicyContract.for_robot(robots[0], "pim").to_json())
    edit(d)
    with pytest.raises(PimdError) as e:
        PolicyContract.from_json(json.dumps(d), "p.onnx")
    assert str(e.value).startswith("p.onnx") and says in str(e.value), str(e.value)

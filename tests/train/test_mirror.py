"""Mirror operators: involutions, the right left/right partners and signs, heights flipped in y."""
import numpy as np
import pytest
import torch

from pimd.contract import PolicyContract
from pimd.robot_config import load_robot_config
from pimd.train.env import TrainEnv
from pimd.train.config import EnvConfig
from pimd.train.mirror import Mirror, partner
from pimd.train.tiles import build_terrain_world
from pimd.train.world import build_train_world


def _world(robot):
    return build_train_world(load_robot_config(robot), build_terrain_world("flat"))


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_operators_are_involutions(robot):
    w = _world(robot)
    env = TrainEnv(w, EnvConfig(num_envs=4, nthread=0))
    m = env.mirror
    g = torch.Generator().manual_seed(0)
    n, o, c = w.n_policy, env.one_step, env.critic_dim
    for fn, dim in ((m.actions, n), (m.step, o), (m.history, o * env.H), (m.heights, env.grid.size), (m.critic, c)):
        x = torch.randn(5, dim, generator=g)
        assert torch.equal(fn(fn(x)), x)
        assert not torch.equal(fn(x), x)
    env.close()


@pytest.mark.parametrize("robot,pairs", [
    ("h1", {"left_hip_roll_joint": ("right_hip_roll_joint", -1), "left_hip_yaw_joint": ("right_hip_yaw_joint", -1),
            "left_hip_pitch_joint": ("right_hip_pitch_joint", 1), "left_knee_joint": ("right_knee_joint", 1),
            "left_ankle_joint": ("right_ankle_joint", 1), "torso_joint": ("torso_joint", -1),
            "right_shoulder_roll_joint": ("left_shoulder_roll_joint", -1), "left_elbow_joint": ("right_elbow_joint", 1)}),
    ("gr1", {"l_hip_roll": ("r_hip_roll", -1), "l_ankle_roll": ("r_ankle_roll", -1), "l_ankle_pitch": ("r_ankle_pitch", 1),
             "waist_yaw": ("waist_yaw", -1), "waist_pitch": ("waist_pitch", 1), "waist_roll": ("waist_roll", -1),
             "r_shoulder_yaw": ("l_shoulder_yaw", -1), "l_shoulder_pitch": ("r_shoulder_pitch", 1)}),
])
def test_joint_partners_and_signs(robot, pairs):
    w = _world(robot)
    m = Mirror.build(w.model, w.contract)
    names = w.contract.joint_names
    for j, (p, s) in pairs.items():
        k = names.index(j)
        assert names[m.act_perm[k]] == p and m.act_sign[k] == s
    # the default pose is symmetric: mirroring it gives it back
    d = np.asarray(w.contract.default_joint_pos)
    assert np.allclose(m.actions(d[None])[0], d)


def test_partner_names():
    assert partner("left_knee_joint") == "right_knee_joint" and partner("r_hip_yaw") == "l_hip_yaw"
    assert partner("waist_roll") == "waist_roll"


def test_one_step_vector_terms_and_heights():
    w = _world("gr1")
    c = PolicyContract.for_robot(w.robot, "pim")
    m = Mirror.build(w.model, c)
    step = np.zeros((1, c.one_step_dim), dtype=np.float32)
    step[0, :9] = [1, 2, 3, 4, 5, 6, 7, 8, 9]  # commands, angular velocity, gravity
    out = m.step(step)[0, :9]
    assert np.allclose(out, [1, -2, -3, -4, 5, -6, 7, -8, 9])
    pts = c.heights.points()
    assert np.allclose(pts[m.height_perm], pts * [1, -1])

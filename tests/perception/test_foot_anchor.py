"""The foot anchor ties the sampled base z to the map under standing feet; the scripted robot's
feet stand on the terrain (the anchor's premise)."""
import mujoco
import numpy as np
import pytest

from pimd.perception.elevation_map import ElevationMap
from pimd.perception.foot_anchor import FootAnchor
from pimd.perception.mount import MountKinematics
from pimd.perception.scripted_motion import ScriptedRobot, WalkPath
from pimd.robot_config import load_robot_config
from pimd.terrain import Box, Terrain

SOLES_B = np.array([[0.0, 0.2, -0.98], [0.0, -0.2, -0.98]])  # both feet 0.98 m under the base


def flat_map(z: float = 0.0) -> ElevationMap:
    m = ElevationMap()
    rng = np.random.default_rng(0)
    for k in range(4):
        xy = rng.uniform(-1.9, 1.9, (20000, 2))
        pts = np.column_stack([xy, z + rng.normal(0, 0.005, len(xy))])
        m.update(pts, np.array([1.0, 0.0, 3.0]), 0.1 * k)  # seen from high up (not right above the feet: the body blinds that)
    assert m.valid.mean() > 0.9
    return m


def test_an_injected_z_drift_is_pulled_back_to_the_feet():
    m, a = flat_map(), FootAnchor()
    p_est = np.array([0.0, 0.0, 0.98 + 0.04])  # odometry 4 cm high: the feet would float above the map
    for _ in range(20):
        a.update(m, p_est, np.eye(3), SOLES_B)
    assert a.updates == 20
    assert abs((p_est[2] + a.offset_m) - 0.98) < 0.003  # corrected base z: back at the feet's height


def test_a_raised_swing_foot_does_not_count():
    m, a = flat_map(), FootAnchor()
    soles = SOLES_B + [[0, 0, 0], [0, 0, 0.12]]  # right foot 12 cm up (swinging)
    for _ in range(20):
        a.update(m, np.array([0.0, 0.0, 0.98 - 0.02]), np.eye(3), soles)
    assert abs(a.offset_m - 0.02) < 0.003  # from the standing foot alone


def test_no_confident_map_under_the_feet_leaves_the_base_alone():
    a = FootAnchor()
    a.update(ElevationMap(), np.array([0.0, 0.0, 1.5]), np.eye(3), SOLES_B)
    assert a.offset_m == 0.0 and a.updates == 0


def test_a_far_residual_is_gated():
    m, a = flat_map(), FootAnchor()
    a.update(m, np.array([0.0, 0.0, 0.98 + 0.2]), np.eye(3), SOLES_B)  # 20 cm: not a standing foot
    assert a.offset_m == 0.0


@pytest.mark.parametrize("t", [0.0, 4.4, 6.1, 8.0, 9.0])
def test_scripted_robot_stands_on_the_stairs_and_kinematics_find_its_soles(t):
    h1 = load_robot_config("h1")
    steps = tuple(Box((1.15 + 0.3 * i, 0.0, 0.075 * (i + 1)), (0.15, 1.5, 0.075 * (i + 1))) for i in range(4))
    terrain = Terrain("steps", steps)
    bot = ScriptedRobot(h1, terrain, WalkPath(speed=0.5, stand_s=1.0, goal_x=3.5))
    bot.set_time(t)
    mk = MountKinematics(h1)
    mk.base_from_sensor(bot.joint_positions())
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, bot.base_quat)
    soles = bot.base_pos + mk.soles() @ r.reshape(3, 3).T
    for s, leg in zip(soles, bot.legs):
        c = leg.sole_corners(bot.data)
        xs = np.linspace(c[:, 0].min(), c[:, 0].max(), 6)
        ground = terrain.height(xs, np.full_like(xs, s[1])).max()
        assert abs(s[2] - ground) < 0.005  # on the highest terrain under the sole, neither floating nor sunk

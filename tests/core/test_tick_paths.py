"""The control tick's cheap paths give what the plain formulations give: terrain heights, height
encoding, the observation ring, the safety checks' fused passes, MjData views of copies."""
import copy
import dataclasses
import logging
import math

import mujoco
import numpy as np
import pytest

from pimd.contract import HeightGrid, PolicyContract
from pimd.drivers.base import JointCommand
from pimd.drivers.emulated import EmulatedDriver
from pimd.drivers.emulator import Emulator
from pimd.heights import GroundTruthHeights, HeightEncoder
from pimd.kinematics import BaseHeight
from pimd.observation import Observer
from pimd.robot_config import load_robot_config
from pimd.safety import Safety
from pimd.terrain import TERRAIN_NAMES, make_terrain
from pimd.tick_kernels import action_targets, encode_heights, scan_state

GRID = HeightGrid(nx=12, ny=8, length_x=1.6, length_y=1.0, offset=0.5, scale=5.0, clip=1.0)


@pytest.fixture(scope="module")
def h1():
    return load_robot_config("h1")


def plain_height(terrain, x, y):
    """The highest edge spanning each point, by broadcasting over every edge, floor 0."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    px, py = x.reshape(-1, 1), y.reshape(-1, 1)
    x0, z0, x1, z1, hy, cy = (terrain._edges[:, i] for i in range(6))
    t = (px - x0) / (x1 - x0)
    z = z0 + t * (z1 - z0)
    inside = (t >= 0) & (t <= 1) & (np.abs(py - cy) <= hy)
    return np.maximum(np.where(inside, z, -np.inf).max(axis=1, initial=-np.inf), 0.0).reshape(x.shape)


@pytest.mark.parametrize("name", TERRAIN_NAMES)
def test_terrain_heights_match_the_plain_formulation(name):
    terrain = make_terrain(name)
    rng = np.random.default_rng(0)
    e = terrain._edges
    # random points plus the edges' own end points and side faces, where the boundary tests bite
    x = np.concatenate([rng.uniform(-3, 20, 4000), e[:, 0], e[:, 2]])
    y = np.concatenate([rng.uniform(-2, 2, 4000), e[:, 5] + e[:, 4], e[:, 5] - e[:, 4]])
    assert np.array_equal(terrain.height(x, y), plain_height(terrain, x, y))
    assert np.array_equal(terrain.heights_at(x, y), plain_height(terrain, x, y))
    assert terrain.height(0.3, 0.1).shape == () and terrain.height(x.reshape(2, -1), 0.0).shape == (2, len(x) // 2)


def test_ground_truth_grid_placed_by_the_pose():
    terrain = make_terrain("stairs_up", start=0.2)
    pos, yaw = np.array([0.4, -0.3, 1.0]), 0.7
    quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    sample = GroundTruthHeights(terrain, GRID, lambda: (pos, quat)).sample()
    p = GRID.points()
    c, s = np.cos(yaw), np.sin(yaw)
    want = terrain.height(pos[0] + c * p[:, 0] - s * p[:, 1], pos[1] + s * p[:, 0] + c * p[:, 1])
    assert np.allclose(sample.z, want, atol=1e-12) and sample.base_z == 1.0
    flat = GroundTruthHeights(make_terrain("flat"), GRID, lambda: (pos, quat)).sample()
    assert np.array_equal(flat.z, np.zeros(GRID.size))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_height_encoder_is_the_grids_encode(dtype):
    enc, rng = HeightEncoder(GRID), np.random.default_rng(1)
    for _ in range(200):
        z = (rng.normal(size=GRID.size) * rng.uniform(0.01, 3)).astype(dtype)
        base = float(rng.normal())
        got, want = enc(z, base), GRID.encode(z, base)
        assert got.dtype == want.dtype == np.float32 and np.array_equal(got, want)
        assert enc.finite
    z[5] = np.nan
    assert np.array_equal(enc(z, 0.2), GRID.encode(z, 0.2), equal_nan=True) and not enc.finite
    z[5] = 0.0
    enc(z, np.inf)
    assert not enc.finite


@pytest.mark.parametrize("order", ["newest_first", "newest_last"])
def test_observation_ring_is_the_shifted_history(h1, order):
    c = dataclasses.replace(PolicyContract.for_robot(h1), history_order=order, history_length=4)
    obs, rng = Observer(c), np.random.default_rng(2)
    plain = None
    for k in range(11):
        if k == 7:  # a reset starts over: the next push fills the history again
            obs.reset()
            plain = None
        args = (rng.normal(size=3).astype(np.float32), rng.normal(size=3), rng.normal(size=3),
                rng.normal(size=19), rng.normal(size=19))
        flat = obs.push(*args).copy()
        step = obs.one_step_obs(*args).copy()
        if plain is None:
            plain = np.tile(step, (4, 1))
        elif order == "newest_first":
            plain = np.vstack([step, plain[:-1]])
        else:
            plain = np.vstack([plain[1:], step])
        assert np.array_equal(flat, plain.reshape(-1)) and np.array_equal(obs.history, plain)
        obs.last_action[:] = np.clip(rng.normal(size=19).astype(np.float32) * 200, -c.action_clip, c.action_clip)


def test_check_finite_trips_on_nan_and_inf_only(h1):
    safety = Safety(h1)
    for values in (np.zeros(19), np.full(7, 1e300), np.arange(5), np.ones((2, 3)), np.ones(9, dtype=np.float32)):
        assert safety.check_finite("x", values, 0)
    assert not safety.trips
    for k, values in enumerate((np.array([0.0, np.nan, 1.0]), np.array([np.inf, 1e30, -np.inf], dtype=np.float32),
                                np.array([[0.0, np.nan], [np.inf, 1.0]]))):
        assert not safety.check_finite(f"v{k}", values, k)
    assert [(t.monitor, t.value) for t in safety.trips] == [("nan_v0", 1.0), ("nan_v1", 2.0), ("nan_v2", 2.0)]


def check_joints(safety: Safety, q: np.ndarray, dq: np.ndarray, tick: int) -> None:
    """The loop's path: the state scan finds the joints, safety trips on them."""
    _, _, i_lim, i_vel = scan_state(q, dq, np.array([1.0, 0, 0, 0]), np.zeros(3), safety.q_low, safety.q_high,
                                    safety.dq_max, np.empty(3))
    safety.report_joints(i_lim, i_vel, q, dq, tick)


def test_joint_checks_name_the_worst_joint_and_its_limit(h1, caplog):
    safety = Safety(h1)
    n = len(h1.joint_names)
    q, dq = np.zeros(n), np.zeros(n)
    check_joints(safety, q, dq, 0)
    assert not safety.trips
    knee = h1.joint_names.index("left_knee_joint")
    q[knee] = safety.q_high[knee]  # on the limit (margin included) is inside
    dq[3] = -safety.dq_max[3]
    check_joints(safety, q, dq, 1)
    assert not safety.trips
    q[knee] += 0.01
    dq[3] -= 0.5
    with caplog.at_level(logging.ERROR, logger="pimd.safety"):
        check_joints(safety, q, dq, 2)
    assert [t.monitor for t in safety.trips] == ["joint_limit:left_knee_joint", f"joint_velocity:{h1.joint_names[3]}"]
    assert safety.trips[0].value == q[knee] and safety.trips[0].threshold == safety.q_high[knee]
    assert safety.trips[1].value == dq[3] and safety.trips[1].threshold == safety.dq_max[3]
    assert f"value {q[knee]:.4g} vs threshold {safety.q_high[knee]:.4g}" in caplog.text


def pd_command(q_target, kp, dq_target=None, kd=None, tau_ff=None) -> JointCommand:
    n = len(q_target)
    z = np.zeros(n)
    return JointCommand(q=np.asarray(q_target, float), dq=z if dq_target is None else dq_target, kp=kp,
                        kd=z if kd is None else kd, tau_ff=z if tau_ff is None else tau_ff)


def test_torque_streak_counts_consecutive_saturated_ticks(h1):
    safety = Safety(h1)
    n, need = len(h1.joint_names), safety.cfg.torque_saturation_ticks
    q = np.zeros(n)
    tau = np.zeros(n)
    tau[2] = -safety.tau_sat[2]  # at the limit counts
    sat, calm = pd_command(tau, np.ones(n)), pd_command(np.zeros(n), np.ones(n))
    for tick in range(need - 1):
        safety.check_torque(sat, q, q, tick)
    safety.check_torque(calm, q, q, need)  # one unsaturated tick restarts the count
    assert safety.sat_streak.max() == 0
    for tick in range(need):
        safety.check_torque(sat, q, q, need + 1 + tick)
    assert [(t.monitor, t.value) for t in safety.trips] == [(f"torque_saturation:{h1.joint_names[2]}", float(need))]
    assert safety.trips[0].tick == 2 * need


def test_torque_check_uses_the_motors_pd_law(h1):
    safety, rng = Safety(h1), np.random.default_rng(5)
    n = len(h1.joint_names)
    for _ in range(50):
        q, dq = rng.normal(size=n), rng.normal(size=n) * 5
        cmd = pd_command(rng.normal(size=n), rng.uniform(0, 300, n), rng.normal(size=n), rng.uniform(0, 10, n),
                         rng.normal(size=n) * 20)
        tau = cmd.kp * (cmd.q - q) + cmd.kd * (cmd.dq - dq) + cmd.tau_ff
        before = safety.sat_streak.copy()
        safety.check_torque(cmd, q, dq, 0)
        want = np.where(np.abs(tau) >= safety.tau_sat, before + 1, 0)
        assert np.array_equal(safety.sat_streak, want)


def test_copies_read_their_own_mujoco_data(h1):
    emu = Emulator(h1, make_terrain("flat"))
    twin = copy.deepcopy(emu)
    for _ in range(30):
        twin.step_tick()
    s = twin.state(0.0)
    assert np.abs(s.q - twin.data.qpos[twin.qadr]).max() < 0.01  # the noise is 0.0005 rad
    assert not np.allclose(s.q, emu.data.qpos[emu.qadr], atol=1e-3)
    bh = BaseHeight(h1, h1.joint_names)
    q, quat = np.zeros(len(h1.joint_names)), np.array([1.0, 0.0, 0.0, 0.0])
    assert copy.deepcopy(bh)(q, quat) == bh(q, quat) > 0.5


def test_emulated_driver_reads_the_sample_taken_after_physics(h1):
    emu = Emulator(h1, make_terrain("flat"))
    driver = EmulatedDriver(emu)
    driver.start()
    first = driver.read()  # nothing stepped yet: sampled on the spot
    assert first is not None and first.seq == 0 and driver.read() is None
    emu.step_tick()
    s = driver.read()
    assert s.seq == 1 and np.abs(s.q - emu.data.qpos[emu.qadr]).max() < 0.01 and driver.read() is None


def plain_gravity(quat: np.ndarray) -> np.ndarray:
    """R(quat)^T (0, 0, -1), the rotation matrix's third row negated, for a unit quaternion (and
    the same expression applied as is to any other)."""
    w, x, y, z = quat
    return np.array([-2.0 * (x * z - w * y), -2.0 * (y * z + w * x), -(1.0 - 2.0 * (x * x + y * y))])


def test_state_scan_is_gravity_tilt_and_joint_checks(h1):
    safety, rng = Safety(h1), np.random.default_rng(6)
    n = len(h1.joint_names)
    for k in range(300):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat) * (1.0 + rng.uniform(-0.04, 0.04))  # off unit within QUAT_NORM_TOL: applied as is
        q = rng.uniform(safety.q_low - 0.05, safety.q_high + 0.05)
        dq = rng.normal(size=n) * safety.dq_max
        for a in (quat, q, dq):
            a.flags.writeable = False  # read-only state arrays (frombuffer views) are taken as they are
        gravity = np.empty(3)
        ok, tilt, i_lim, i_vel = scan_state(q, dq, quat, np.zeros(3), safety.q_low, safety.q_high, safety.dq_max, gravity)
        assert ok and np.array_equal(gravity, plain_gravity(quat))
        assert tilt == math.acos(min(1.0, max(-1.0, -gravity[2])))
        over = np.maximum(safety.q_low - q, q - safety.q_high)
        fast = np.abs(dq) - safety.dq_max
        assert i_lim == (int(over.argmax()) if over.max() > 0 else -1)
        assert i_vel == (int(fast.argmax()) if fast.max() > 0 else -1)
    for part in range(4):
        arrays = [np.zeros(n), np.zeros(n), np.array([1.0, 0, 0, 0]), np.zeros(3)]
        arrays[part][-1] = np.inf if part % 2 else np.nan
        gravity = np.full(3, 7.0)
        assert not scan_state(*arrays, safety.q_low, safety.q_high, safety.dq_max, gravity)[0]
        assert np.all(gravity == 7.0)  # nothing written for a state that is not kept
    for scale in (0.0, 1e-6, 0.94, 1.06, 50.0):  # a quaternion that is no orientation: not kept either
        gravity = np.full(3, 7.0)
        quat = np.array([1.0, 0, 0, 0]) * scale
        assert not scan_state(np.zeros(n), np.zeros(n), quat, np.zeros(3), safety.q_low, safety.q_high, safety.dq_max,
                              gravity)[0]
        assert np.all(gravity == 7.0)


@pytest.mark.parametrize("robot_name", ["h1", "gr1"])
def test_base_height_on_the_leg_chains_is_the_full_models(robot_name):
    robot = load_robot_config(robot_name)
    bh = BaseHeight(robot, robot.joint_names)
    full = mujoco.MjModel.from_xml_path(str(robot.model_path))
    data = mujoco.MjData(full)
    assert bh.model.nbody < full.nbody
    adr = [full.jnt_qposadr[mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in robot.joint_names]
    feet = {mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot.model.foot_bodies}
    soles = [g for g in range(full.ngeom) if full.geom_bodyid[g] in feet and full.geom_contype[g]]  # H1: box, capsule
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(-0.4, 0.4, len(robot.joint_names))
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        data.qpos[3:7], data.qpos[adr] = quat, q
        mujoco.mj_kinematics(full, data)
        low = min(data.geom_xpos[g, 2] - (np.abs(data.geom_xmat[g].reshape(3, 3)[2]) @ full.geom_size[g]
                                          if full.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX else  # a capsule
                                          abs(data.geom_xmat[g, 8]) * full.geom_size[g, 1] + full.geom_size[g, 0])
                  for g in soles)
        assert bh(q, quat) == pytest.approx(data.qpos[2] - low, abs=1e-12)


def test_compiled_steps_refuse_arrays_of_the_wrong_size(h1):
    """They index without bounds checks: a wrong size must be refused before any element is read
    or written (a policy output 4 wider once corrupted the heap)."""
    safety = Safety(h1)
    n = len(h1.joint_names)
    gravity = np.full(3, 7.0)
    for q, dq, quat, gyro in ((np.zeros(n - 3), np.zeros(n), np.array([1.0, 0, 0, 0]), np.zeros(3)),
                              (np.zeros(n), np.zeros(n + 3), np.array([1.0, 0, 0, 0]), np.zeros(3)),
                              (np.zeros(n), np.zeros(n), np.array([1.0, 0, 0]), np.zeros(3)),
                              (np.zeros(n), np.zeros(n), np.array([1.0, 0, 0, 0]), np.zeros(4))):
        assert not scan_state(q, dq, quat, gyro, safety.q_low, safety.q_high, safety.dq_max, gravity)[0]
    assert np.all(gravity == 7.0)
    k = 19
    ones = np.ones(k)
    for raw, last in ((np.zeros(k + 4), np.zeros(k, np.float32)), (np.zeros(0), np.zeros(k, np.float32)),
                      (np.zeros(k), np.zeros(k - 1, np.float32))):
        out = np.full(k, 5.0)
        assert not action_targets(raw, -ones, ones, last, ones, ones, -ones, ones, out)
        assert np.all(out == 5.0)
    out = np.zeros(96, np.float32)
    assert not encode_heights(np.zeros(90), 0.0, 0.0, 1.0, 1.0, out)
    assert np.isnan(out).all()


@pytest.mark.parametrize("norm,usable", [(0.96, True), (1.04, True), (0.94, False), (1.06, False)])
def test_a_quaternion_more_than_five_hundredths_off_unit_is_refused(norm, usable):
    """The README's figure: an IMU quaternion whose norm is more than 0.05 from 1 is malformed
    (malformed_imu_quat_norm, the norm as its value); within it, it is applied as it is."""
    robot = load_robot_config("h1")
    safety = Safety(robot)
    n = len(robot.joint_names)
    q = np.array([robot.default_pose[j] for j in robot.joint_names])
    quat = np.array([0.8, 0.0, 0.6, 0.0]) * norm
    ok, *_ = scan_state(q, np.zeros(n), quat, np.zeros(3), safety.q_low, safety.q_high, safety.dq_max, np.zeros(3))
    assert ok == usable
    safety.check_unit_quaternion(quat, 0)
    assert [(t.monitor, round(t.value, 6)) for t in safety.trips] == ([] if usable else
                                                                      [("malformed_imu_quat_norm", norm)])

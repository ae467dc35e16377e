"""GR-1 closed-chain ankle model (gr1_t{1,2}_closed.xml) and the emulator on it.

MuJoCo's passive ankle pitch/roll are compared with AnklePair.forward of MuJoCo's motor angles:
with the base pinned over a grid of PD-held motor positions, and on the emulated robot while it
hangs in the hoist, after the hoist lets go, standing 10 s and moving its ankles. Ankle motor
gains: the stand gains are passed straight through (upper motor gets the ankle pitch kp/kd,
lower motor the ankle roll kp/kd), as Fourier's software does; only positions are mapped.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pimd.drivers.base import JointCommand
from pimd.drivers.emulator import Emulator, EmulatorConfig
from pimd.drivers.gr1.ankle import AnkleGeometry, AnklePair
from pimd.drivers.gr1.closed_chain import (
    ANKLE_JOINTS, ANKLE_MOTORS, ankle_pose, closed_chain_emulator, closed_model_path, motor_joint_names,
)
from pimd.drivers.models import gr1
from pimd.drivers.models.gr1_closed import motor_effort
from pimd.drivers.mujoco_world import build_world, bundled_model
from pimd.errors import ConfigError
from pimd.robot_config import load_robot_config
from pimd.terrain import make_terrain

VARIANTS = ("T1", "T2")
MOTORS = tuple(ANKLE_MOTORS[j] for j in ANKLE_JOINTS)  # l upper, l lower, r upper, r lower
ANKLE_TOL = 1e-4  # rad: MuJoCo's passive ankle vs the Pinocchio mapping
ROD_TOL = 3e-6  # m: rod length error (equality constraint violation); measured <= 1e-6
SWEEP_SPEED = 2.0  # rad/s of motor angle between grid points


def load(variant: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(bundled_model(f"gr1_{variant.lower()}_closed")))


def hinges(m: mujoco.MjModel) -> list[str]:
    return [m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]


def rod_error(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """Worst |rod length - its target| over the four tendon equalities."""
    ten = m.eq_obj1id
    return float(np.max(np.abs(d.ten_length[ten] - m.tendon_length0[ten] - m.eq_data[:, 0])))


def adr(m: mujoco.MjModel, names, field: str) -> np.ndarray:
    return np.array([getattr(m, field)[m.joint(n).id] for n in names])


@pytest.mark.parametrize("variant", VARIANTS)
def test_closed_model_joints_actuators_masses(variant: str) -> None:
    m, serial = load(variant), mujoco.MjModel.from_xml_path(str(bundled_model(f"gr1_{variant.lower()}")))
    want = []
    for j in hinges(serial):  # each side's motors right after its ankle roll
        want.append(j)
        if j.endswith("_ankle_roll"):
            want += [f"{j[0]}_ankle_upper_motor", f"{j[0]}_ankle_lower_motor"]
    assert hinges(m) == want
    robot = load_robot_config("gr1", variant)
    assert [m.actuator(i).name for i in range(m.nu)] == list(motor_joint_names(robot))
    for i in range(m.nu):
        assert m.joint(m.actuator_trnid[i, 0]).name == m.actuator(i).name
    for j in ANKLE_JOINTS:  # passive, limits kept
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, j) == -1
        assert np.allclose(m.jnt_range[m.joint(j).id], serial.jnt_range[serial.joint(j).id])
    # everything else as in the serial model; cranks come out of the shank's mass
    assert m.body_subtreemass[0] == pytest.approx(serial.body_subtreemass[0], abs=1e-9)
    for body in ("base", "l_thigh_pitch", "l_foot", "r_foot", "torso"):
        assert m.body(body).mass[0] == serial.body(body).mass[0]
    assert m.body("l_shank_pitch").mass[0] + m.body("l_ankle_upper_crank").mass[0] \
        + m.body("l_ankle_lower_crank").mass[0] == pytest.approx(serial.body("l_shank_pitch").mass[0])
    # motor effort: each serial ankle effort reachable alone through J^T at the zero pose
    v = gr1.VARIANTS[f"gr1_{variant.lower()}"]
    effort = m.actuator_ctrlrange[m.actuator("l_ankle_upper_motor").id, 1]
    assert effort == motor_effort(AnkleGeometry.for_variant(variant), v.ankle_pitch, v.ankle_roll)
    jac = AnklePair(AnkleGeometry.for_variant(variant)).jacobian(np.zeros((2, 2)))[0]
    reach = np.abs(jac.T) @ np.full(2, effort)  # pure pitch: both motors together; pure roll: opposed
    assert reach[0] >= v.ankle_pitch and abs(jac[:, 1] @ (effort, -effort)) >= v.ankle_roll


@pytest.mark.parametrize("variant", VARIANTS)
def test_zero_pose_rods_vertical_and_their_length(variant: str) -> None:
    m, g = load(variant), AnkleGeometry.for_variant(variant)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for p in "lr":
        for rod in ("upper", "lower"):
            top, bottom = d.site(f"{p}_ankle_{rod}_crank_tip").xpos, d.site(f"{p}_ankle_{rod}_rod_end").xpos
            # vertical and its length, up to the tables' rounding (T2: 2.5 um)
            assert np.allclose(top[:2], bottom[:2], atol=5e-6), (p, rod)
            length = getattr(g, f"rod_length_{rod}")
            assert top[2] - bottom[2] == pytest.approx(length, abs=5e-6)
            # the loop holds each rod at exactly its length (tendon length0 + offset)
            i = next(k for k in range(m.neq) if m.eq(k).name == f"{p}_ankle_{rod}_rod")
            ten = m.eq_obj1id[i]
            assert m.tendon(ten).name == f"{p}_ankle_{rod}_rod"
            assert m.tendon_length0[ten] + m.eq_data[i, 0] == pytest.approx(length, abs=1e-12)


@pytest.mark.parametrize("variant", VARIANTS)
def test_passive_ankle_follows_the_motors_over_a_grid(variant: str) -> None:
    """Base pinned in the air (feet hanging), both ankles' motors PD-held over a motor grid that
    covers the workspace; the loop stays closed every step."""
    m = build_world(bundled_model(f"gr1_{variant.lower()}_closed"), make_terrain("flat"))
    d = mujoco.MjData(m)
    g = AnkleGeometry.for_variant(variant)
    pair = AnklePair(g)
    mq, mv, aq = adr(m, MOTORS, "jnt_qposadr"), adr(m, MOTORS, "jnt_dofadr"), adr(m, ANKLE_JOINTS, "jnt_qposadr")
    act = np.array([m.actuator(n).id for n in MOTORS])
    d.qpos[2] = 1.5
    d.qpos[mq] = pair.inverse(np.zeros((2, 2))).motors.ravel()  # on the loop (qpos0 is ~3 um off on T2)
    pinned = d.qpos[:7].copy()
    mujoco.mj_forward(m, d)
    lo, hi = m.jnt_range[m.joint("l_ankle_upper_motor").id]
    # motor grid along (upper + lower) / 2 (~pitch) and (upper - lower) / 2 (~roll), sized by J
    half_max = g.roll_limits[1] * abs(pair.jacobian(np.zeros((2, 2)))[0, 0, 1])
    margin = 0.02  # rad inside the ankle joint limits: the grid tests the rods, not the limit stops
    grid = []
    for row, mean in enumerate(np.linspace(lo, hi, 11)):
        halves = np.linspace(-half_max, half_max, 9)
        for half in halves if row % 2 == 0 else halves[::-1]:  # a boustrophedon: a continuous sweep
            u, w = mean + half, mean - half
            sol = pair.forward(np.array([[u, w], [u, w]]))
            p, r = sol.pose[0]
            if not sol.clamped.any() and g.pitch_limits[0] + margin < p < g.pitch_limits[1] - margin \
                    and abs(r) < g.roll_limits[1] - margin:
                grid.append(np.array([u, w, u, w]))
    assert len(grid) >= 40
    worst_rod = worst_ankle = 0.0
    target = d.qpos[mq].copy()
    dt = m.opt.timestep
    for point in grid:
        start = target
        ramp = max(25, int(np.ceil(np.max(np.abs(point - start)) / (SWEEP_SPEED * dt))))
        for k in range(ramp + 100):  # ramp to the next grid point, then held 0.2 s
            target = start + (point - start) * min(1.0, (k + 1) / ramp)
            d.qpos[:7], d.qvel[:6] = pinned, 0.0
            d.ctrl[act] = np.clip(300.0 * (target - d.qpos[mq]) - 5.0 * d.qvel[mv], -50.0, 50.0)
            mujoco.mj_step(m, d)
            worst_rod = max(worst_rod, rod_error(m, d))
        assert np.allclose(d.qpos[mq], point, atol=2e-3)  # held there
        pose = pair.forward(d.qpos[mq].reshape(2, 2)).pose.ravel()
        worst_ankle = max(worst_ankle, float(np.max(np.abs(pose - d.qpos[aq]))))
    assert worst_rod < ROD_TOL, f"rods stretched {worst_rod:.2e} m"
    assert worst_ankle < ANKLE_TOL, f"passive ankle {worst_ankle:.2e} rad from AnklePair.forward"


def _command(robot, pair: AnklePair, default_q: np.ndarray, slots: list[int], offset: np.ndarray) -> JointCommand:
    names = robot.joint_names
    q = default_q.copy()
    q[slots] = pair.inverse(ankle_pose(robot.default_pose) + offset).motors.ravel()
    kp = np.array([robot.stand.kp[j] for j in names])  # ankle slots: straight to the motors
    kd = np.array([robot.stand.kd[j] for j in names])
    z = np.zeros(len(names))
    return JointCommand(q=q, dq=z, kp=kp, kd=kd, tau_ff=z.copy())


@pytest.mark.parametrize("variant", VARIANTS)
def test_emulated_gr1_stands_and_moves_on_the_closed_model(variant: str) -> None:
    """Hoist (ankles moving) until it lets go, 10 s standing still, 4 s moving the ankles; every
    tick the driver's view (forward of the reported motor angles) is checked against MuJoCo."""
    robot = load_robot_config("gr1", variant)
    cfg = EmulatorConfig(joint_pos_noise=0.0, joint_vel_noise=0.0)  # compare the mapping, not noise
    emu = closed_chain_emulator(robot, make_terrain("flat"), cfg)
    assert emu.joint_names == motor_joint_names(robot) and emu.model.nu == len(robot.joint_names)
    driver_pair = AnklePair(AnkleGeometry.for_variant(variant))  # the driver's own, warm-started
    slots = [robot.joint_names.index(j) for j in ANKLE_JOINTS]
    tick = cfg.physics_dt * cfg.decimation
    worst = {"hoist": 0.0, "stand": 0.0, "move": 0.0}
    worst_rod = 0.0

    def moving(t: float) -> np.ndarray:  # both feet: pitch and roll 0.01 rad at 0.5 and 0.7 Hz
        # (a 0.02 rad pitch sway topples the serial model too: the stand PD does not balance)
        return np.tile([0.01 * np.sin(np.pi * t), 0.01 * np.sin(1.4 * np.pi * t)], (2, 1))

    def run(phase: str, ticks: int, offset) -> None:
        nonlocal worst_rod
        for _ in range(ticks):
            emu.apply(_command(robot, driver_pair, emu.default_q, slots, offset(emu.time)))
            emu.step_tick()
            motors = emu.state(emu.time).q[slots].reshape(2, 2)  # what the robot reports: motor space
            seen = driver_pair.forward(motors).pose.ravel()
            worst[phase] = max(worst[phase], float(np.max(np.abs(seen - emu.joint_positions(ANKLE_JOINTS)))))
            worst_rod = max(worst_rod, rod_error(emu.model, emu.data))
            if phase == "hoist" and not emu.hoist.attached:
                return

    assert np.allclose(emu.joint_positions(MOTORS), emu.default_q[slots])  # spawned on the motor default
    run("hoist", int(6.0 / tick), moving)
    assert not emu.hoist.attached, "the hoist never let go: the motor-space pose check failed"
    z0 = emu.base_height_above_terrain()
    worst_dz = worst_tilt = 0.0
    for _ in range(int(10.0 / tick)):
        run("stand", 1, lambda t: np.zeros((2, 2)))
        worst_dz = max(worst_dz, abs(emu.base_height_above_terrain() - z0))
        worst_tilt = max(worst_tilt, emu.tilt())
    assert worst_dz < 0.02 and worst_tilt < 0.06, f"stand: height moved {worst_dz:.3f} m, tilt {worst_tilt:.3f} rad"
    run("move", int(4.0 / tick), moving)
    assert emu.base_height_above_terrain() > 0.8 and emu.tilt() < 0.1
    assert max(worst.values()) < ANKLE_TOL, f"driver's ankle vs MuJoCo's passive ankle (rad): {worst}"
    assert worst_rod < ROD_TOL, f"rods stretched {worst_rod:.2e} m"


def test_closed_chain_emulator_errors() -> None:
    h1 = load_robot_config("h1")
    with pytest.raises(ConfigError, match="closed-chain ankle model is for GR-1"):
        closed_chain_emulator(h1, make_terrain("flat"))
    robot = load_robot_config("gr1", "T2")
    assert closed_model_path(robot).name == "gr1_t2_closed.xml"
    with pytest.raises(ConfigError, match="no default position for actuated joint 'l_ankle_upper_motor'"):
        Emulator(robot, make_terrain("flat"), model_path=closed_model_path(robot), actuated=motor_joint_names(robot))
    with pytest.raises(ConfigError, match="model has no actuator 'l_ankle_pitch'"):
        Emulator(robot, make_terrain("flat"), model_path=closed_model_path(robot))
    with pytest.raises(ConfigError, match="emulator model has no joint 'ankle'"):
        closed_chain_emulator(robot, make_terrain("flat")).joint_positions(["ankle"])

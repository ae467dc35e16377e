"""The GR-1 driver in joint space over motor-space actuators: state and commands mapped through
the parallel ankles (against the serial-ankle face and against MuJoCo's closed chain), clamped
targets and bad commands reported, never raised; and the control loop damping the robot after
consecutive losses from a misbehaving robot, over FSA-UDP and over CAN."""
from __future__ import annotations

import asyncio
import collections
import logging
import math
import time

import mujoco
import numpy as np
import pytest

from pimd.cli import default_policy
from pimd.clock import LockstepClock
from pimd.drivers.base import JointCommand
from pimd.drivers.emulator import EmulatorConfig
from pimd.drivers.gr1.closed_chain import closed_chain_emulator
from pimd.drivers.gr1.config import merge
from pimd.drivers.gr1.driver import GR1ImuError, make_can_driver, make_fsa_driver
from pimd.drivers.gr1.fsa_face import FsaFace
from pimd.drivers.gr1.fsa_protocol import FsaCommand
from pimd.drivers.gr1.motor_space import MotorSpace
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.runtime import load_policy
from pimd.sequence import Sequence
from pimd.terrain import make_terrain

QUICK = {"stop_damping_s": 0.04, "discovery_timeout_s": 0.1, "reply_timeout_s": 0.03}  # lenient: a busy test machine
ANKLES = ("l_ankle_pitch", "l_ankle_roll", "r_ankle_pitch", "r_ankle_roll")


def wait_for(pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while not (value := pred()) and time.monotonic() < end:
        time.sleep(0.002)
    return value


def stand_command(robot, **q_over) -> JointCommand:
    names = robot.joint_names
    pose = {**robot.default_pose, **q_over}
    q = np.array([pose[j] for j in names])
    return JointCommand(q=q, dq=np.zeros(len(q)), kp=np.array([robot.stand.kp[j] for j in names]),
                        kd=np.array([robot.stand.kd[j] for j in names]), tau_ff=np.zeros(len(q)))


def test_state_in_joint_space_from_motor_space_actuators(fsa_face, gr1, make_state):
    state = make_state(gr1, {"l_ankle_pitch": -0.6, "l_ankle_roll": 0.3, "r_ankle_pitch": 0.25, "r_ankle_roll": -0.35})
    names = gr1.joint_names
    rng = np.random.default_rng(2)
    state.dq[:] = rng.normal(size=len(names))
    state.tau[:] = rng.normal(size=len(names)) * 5
    face = fsa_face(state=state)  # the face turns the ankles to motor angles, rates and torques
    motor = face.motors.q[[names.index(j) for j in ANKLES]]
    assert np.abs(motor - state.q[[names.index(j) for j in ANKLES]]).max() > 0.05  # really different spaces
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))
    d.start()
    try:
        s = d.read()
        assert np.abs(s.q - state.q).max() < 2e-6  # float32 degrees on the wire
        assert np.abs(s.dq - state.dq).max() < 2e-5 and np.abs(s.tau - state.tau).max() < 2e-4
        assert d.stats()["ankle_unreachable"] == 0
    finally:
        d.stop()


def test_ankle_targets_go_out_as_motor_angles_and_gains_unchanged(fsa_face, gr1):
    face = fsa_face(firmware="v2")
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))
    d.start()
    try:
        target = {"l_ankle_pitch": -0.5, "l_ankle_roll": 0.2, "r_ankle_pitch": 0.1, "r_ankle_roll": -0.3}
        cmd = stand_command(gr1, **target)
        d.read()
        d.write(cmd)
        names = gr1.joint_names
        idx = [names.index(j) for j in ANKLES]
        space = MotorSpace(names, d.space.pair.geometry)
        want = space.command_to_motors(cmd.q, cmd.dq, cmd.kp, cmd.kd, cmd.tau_ff).q[idx]
        assert wait_for(lambda: np.allclose(np.radians(face.setpoint_deg[idx]), want, atol=1e-6)
                        and np.array_equal(face.pd_gains[idx, 0], cmd.kp[idx]))
        assert np.array_equal(face.pd_gains[idx, 0], cmd.kp[idx]) and np.array_equal(face.pd_gains[idx, 1], cmd.kd[idx])
        # and what the serial-ankle face makes of those motor laws is the commanded pose
        seen = face.poll()
        assert np.abs(seen.q[idx] - cmd.q[idx]).max() < 1e-5
    finally:
        d.stop()


def test_targets_outside_the_ankle_workspace_are_clamped_and_reported(fsa_face, gr1):
    face = fsa_face()
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))
    d.start()
    d.poll_faults()
    try:
        d.read()
        d.write(stand_command(gr1, l_ankle_pitch=1.5, r_ankle_roll=-2.0))  # must not raise
        faults = {f.source: f for f in d.poll_faults() if f.kind == "ankle_clamped"}
        assert set(faults) == {"fsa:left_ankle", "fsa:right_ankle"}
        assert "pitch 1.5000" in faults["fsa:left_ankle"].message and d.stats()["ankle_clamped"] == 2
        names = gr1.joint_names
        lp, rr = names.index("l_ankle_pitch"), names.index("r_ankle_roll")

        def clamped_pose_applied():
            seen = face.poll()
            return seen is not None and math.isclose(seen.q[lp], gr1.limits["l_ankle_pitch"].upper, abs_tol=1e-5) \
                and math.isclose(seen.q[rr], gr1.limits["r_ankle_roll"].lower, abs_tol=1e-5)

        assert wait_for(clamped_pose_applied)
    finally:
        d.stop()


@pytest.mark.parametrize("bad", ["nan", "shape", "huge"])
def test_a_bad_command_is_reported_and_damping_sent(fsa_face, gr1, bad):
    face = fsa_face()
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))
    d.start()
    d.poll_faults()
    try:
        d.read()
        d.write(stand_command(gr1))
        assert wait_for(lambda: all(m is FsaCommand.POSITION_MODE for m in face.mode))
        cmd = stand_command(gr1)
        if bad == "nan":
            cmd.q[3] = math.nan
        elif bad == "huge":  # finite, but past the float32 fields (in degrees): struct.pack raised out of write
            cmd.kp[2] = 1e39
        else:
            cmd.kd = cmd.kd[:5]
        d.write(cmd)
        assert [f.kind for f in d.poll_faults()] == ["bad_command"] and d.stats()["bad_commands"] == 1
        assert wait_for(lambda: all(m is FsaCommand.CURRENT_MODE for m in face.mode))  # kp 0: host damping (v1)
    finally:
        d.stop()


@pytest.mark.parametrize("fails", ["interrupt", "imu"])
def test_a_start_cut_short_disables_the_actuators_it_enabled(fsa_face, gr1, fails):
    """Ctrl-C (or the IMU failing) after the actuators were enabled: they are disabled again, not left on."""
    face = fsa_face()
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))

    def first_imu():
        assert wait_for(lambda: face.enabled.all())  # the transport enabled every actuator
        if fails == "interrupt":
            raise KeyboardInterrupt
        d.imu.address = ("127.0.0.1", 9)  # nobody answers there
        real_first_imu()

    real_first_imu = d._first_imu
    d._first_imu = first_imu
    with pytest.raises(KeyboardInterrupt if fails == "interrupt" else GR1ImuError):
        d.start()
    assert wait_for(lambda: not face.enabled.any())
    d.stop()  # nothing started: nothing to do, no error


def test_imu_silence_becomes_timeout_streak(gr1, can_motors, imu_thread):
    motors, imu = can_motors(), imu_thread()
    d = make_can_driver(gr1, merge(motors.endpoints(imu=imu.endpoint()), {**QUICK, "loss_limit": 3}))
    d.start()
    d.poll_faults()
    try:
        imu.quiet.set()
        kinds = []
        for _ in range(6):
            s = d.read()
            assert s is not None  # the last IMU sample stands in meanwhile
            d.write(stand_command(gr1))
            kinds.append({(f.source, f.kind) for f in d.poll_faults()})
        # a request already answered when the IMU fell quiet may still arrive (a busy machine): the
        # silence starts at the first or second tick, and the streak trips on its third lost reply
        lost, streak = ("gr1:imu", "timeout"), ("gr1:imu", "timeout_streak")
        first = next(i for i, k in enumerate(kinds) if lost in k)
        assert first <= 1 and all(lost in k for k in kinds[first:])
        assert [streak in k for k in kinds[:first + 3]] == [False] * (first + 2) + [True]
    finally:
        d.stop()


def test_reported_ankles_match_mujocos_passive_closed_chain_joints(gr1):
    """Driver over the FSA face over the closed-chain MuJoCo model, in lockstep: the ankle pitch
    and roll the driver reports (forward solve of the motor angles sent over the wire) against
    MuJoCo's passive ankle joints, while the robot swings its ankles in the hoist, is let go,
    stands, and swings its arms and waist."""
    emu = closed_chain_emulator(gr1, make_terrain("flat"), EmulatorConfig(joint_pos_noise=0.0, joint_vel_noise=0.0))
    face = FsaFace(gr1, ankles="motor")
    endpoints = {"robot": "gr1", "transport": "fsa-udp", **face.open()}
    m = emu.model
    adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in ANKLES]
    names = gr1.joint_names
    idx = [names.index(j) for j in ANKLES]
    arms = [names.index(j) for j in ("l_shoulder_pitch", "r_shoulder_pitch", "waist_yaw")]
    face.publish(emu.state(0.0))
    d = make_fsa_driver(gr1, merge(endpoints, QUICK))
    d.start()
    worst, released, seen = 0.0, None, []
    try:
        for tick in range(340):
            cmd = stand_command(gr1)
            t = tick * 0.02
            if tick < 75:  # in the hoist, from and back to the stand pose
                a = math.sin(math.pi * tick / 75) ** 2
                cmd.q[idx] += a * np.array([0.4 * math.sin(3 * t), 0.25 * math.sin(4 * t), -0.4 * math.sin(3 * t), -0.25 * math.sin(4 * t)])
            elif tick >= 260:  # standing on its own
                cmd.q[arms] += [0.4 * math.sin(3 * t), -0.4 * math.sin(3 * t), 0.2 * math.sin(2 * t)]
            emu.step_tick()
            face.publish(emu.state(0.0))
            s = d.read()
            worst = max(worst, float(np.abs(s.q[idx] - emu.data.qpos[adr]).max()))
            seen.append(emu.data.qpos[adr].copy())
            if released is None and not emu.hoist.attached:
                released = tick
            d.write(cmd)
            d.read()  # the setpoints are in once their actuators have answered this
            applied = face.poll()
            if applied is not None:
                emu.apply(applied)
        assert released is not None and released < 260 and emu.tilt() < 0.1  # let go, and standing
        seen = np.array(seen)
        # standing, the arm swing rocks each ankle joint by 0.7 mrad or more (on the URDF-figured model)
        assert np.ptp(seen[:75], axis=0).min() > 0.2 and np.ptp(seen[260:], axis=0).min() > 5e-4
    finally:
        d.stop()
        face.close()
    assert worst < 1e-4, worst


@pytest.fixture
def policy():
    return load_policy(default_policy("gr1"))


def run_loop(robot, driver, policy, ticks: int, sequence: str, hook=None) -> ControlLoop:
    """The daemon's loop on the real driver, one tick after another as fast as the robot answers."""
    loop = ControlLoop(robot, driver, policy, LockstepClock(policy.contract.dt, lambda: None))
    seq = Sequence.parse(sequence)

    def on_tick(lp):
        seq(lp)
        if hook is not None:
            hook(lp)

    asyncio.run(loop.run(ticks, on_tick))
    return loop


def test_loop_damps_after_consecutive_losses_over_fsa(fsa_face, gr1, policy):
    face = fsa_face()
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))
    limit = d.loss_limit
    marks = {}

    def hook(lp):
        if lp.ticks == 20:  # standing up: a burst of bad replies, each alone only a warning
            face.inject("l_hip_pitch", ["short", "nan", "stranger", "garbled"])
        if lp.ticks == 40:
            face.silence("r_knee_pitch")
            marks["silenced"] = lp.ticks

    loop = run_loop(gr1, d, policy, 60, "stand@0.1", hook)
    trip = loop.safety.latched
    assert trip is not None and trip.monitor == "driver_timeout_streak:fsa:r_knee_pitch", loop.safety.trips
    assert trip.tick == marks["silenced"] + limit - 1 and [t.monitor for t in loop.safety.trips] == [trip.monitor]
    assert loop.modes.mode == Mode.DAMP and loop.modes.history[-1][2].startswith("safety trip 'driver_timeout_streak")
    cmd = loop.last_command
    assert not cmd.kp.any() and (cmd.kd == gr1.stand.damping_kd).all()
    st_ = d.stats()
    assert (st_["short"], st_["nan"], st_["unknown_source"], st_["implausible"]) == (1, 1, 1, 1)
    assert st_["timeouts"] >= 4 + limit and face.pending() == 0


@pytest.mark.parametrize("past, kinds, damped", [(0.02, {"ankle_unreachable"}, False), (0.1, {"beyond_limits"}, True)])
def test_an_ankle_measured_past_its_limits_damps_the_robot(fsa_face, gr1, make_state, policy, past, kinds, damped):
    """The reported ankle pose is clamped into the joint-limit box, so joint_limit cannot see it: the driver does.
    Pitch turns both motors alike: both go `past` rad beyond their angles at the upper pitch limit."""
    face = fsa_face()
    names = gr1.joint_names
    s = make_state(gr1, {"l_ankle_pitch": gr1.limits["l_ankle_pitch"].upper})
    at_limit = face.motors.space.state_to_motors(s.q, s.dq, s.tau)[0]
    motors = [names.index("l_ankle_pitch"), names.index("l_ankle_roll")]
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))

    def hook(lp):
        if lp.ticks == 30:
            with face.motors.lock:
                q = face.motors.q.copy()
                q[motors] = at_limit[motors] + past
                face.motors.q = q

    loop = run_loop(gr1, d, policy, 40, "stand@0.1", hook)
    totals = d.stats()["fault_totals"]
    assert kinds <= set(totals) and ({"ankle_unreachable", "beyond_limits"} - kinds).isdisjoint(totals)
    monitors = [t.monitor for t in loop.safety.trips]
    if damped:
        assert monitors == ["driver_beyond_limits:fsa:left_ankle"] and loop.modes.mode == Mode.DAMP
        assert not loop.last_command.kp.any()
    else:
        assert monitors == [] and loop.modes.mode != Mode.DAMP


def test_a_robot_that_drops_off_the_network_is_one_trip_and_few_lines(fsa_face, gr1, policy, caplog):
    """Every actuator falls silent at once (a cable out): one trip, one line a second per fault kind, not one
    per actuator (34 error lines and ~33 warnings a second before)."""
    face = fsa_face()
    d = make_fsa_driver(gr1, merge(face.endpoints, QUICK))

    def hook(lp):
        if lp.ticks == 20:
            for j in gr1.joint_names:
                face.silence(j)

    with caplog.at_level(logging.WARNING, logger="pimd"):
        loop = run_loop(gr1, d, policy, 100, "stand@0.1", hook)
    assert sorted(t.monitor.split(":")[0] for t in loop.safety.trips) == ["driver_timeout_streak", "state_stale"]
    assert loop.modes.mode == Mode.DAMP
    safety_lines = [r for r in caplog.records if r.name == "pimd.safety"]
    assert sum(r.levelno >= logging.ERROR for r in safety_lines) == 2  # one line per trip
    warnings = [r.getMessage() for r in safety_lines if r.levelno == logging.WARNING]
    by_kind = collections.Counter(m.split()[2].split("/")[1] for m in warnings if m.startswith("driver fault"))
    assert by_kind and max(by_kind.values()) <= 2, by_kind  # 80 ticks: one line, then one with the tally
    assert any("more since tick" in m and "and " in m for m in warnings), warnings


def test_loop_damps_after_consecutive_losses_over_can(gr1, policy, can_motors, imu_thread):
    motors, imu = can_motors(), imu_thread()
    d = make_can_driver(gr1, merge(motors.endpoints(imu=imu.endpoint()), {**QUICK, "reply_timeout_s": 0.02}))
    limit = d.loss_limit
    marks = {}

    def hook(lp):
        if lp.ticks == 20:
            motors.inject("l_hip_pitch", ["wrong_id", "error_frame", "short"])
        if lp.ticks == 40:
            motors.inject("r_knee_pitch", ["silent"] * 100)
            marks["silenced"] = lp.ticks

    loop = run_loop(gr1, d, policy, 60, "stand@0.1", hook)
    trip = loop.safety.latched
    assert trip is not None and trip.monitor == "driver_timeout_streak:can:r_knee_pitch", loop.safety.trips
    assert marks["silenced"] + limit - 2 <= trip.tick <= marks["silenced"] + limit  # the fake may take a frame in flight
    assert loop.modes.mode == Mode.DAMP
    st_ = d.stats()
    assert (st_["unknown_id"], st_["error_frames"], st_["short"]) == (1, 1, 1) and st_["bus_errors"] == 0

"""GR-1 over FSA-UDP against the FSA face on loopback: bring-up order, units, v1 / v2 modes,
bad replies and lost replies counted and reported, consecutive losses -> timeout_streak, the
receive path fuzzed."""
from __future__ import annotations

import dataclasses
import math
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.base import JointCommand
from pimd.drivers.gr1.config import load_fsa_config, merge
from pimd.drivers.gr1.driver import make_fsa_driver
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.fsa_protocol import FsaCommand
from pimd.drivers.gr1.fsa_transport import PLAUSIBLE, FsaTransport, FsaTransportError

QUICK = {"stop_damping_s": 0.04, "discovery_timeout_s": 0.1, "reply_timeout_s": 0.03}  # lenient: a busy test machine


def driver_for(face, robot, **over):
    return make_fsa_driver(robot, merge(face.endpoints, {**QUICK, **over}))


def wait_for(pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while not (value := pred()) and time.monotonic() < end:
        time.sleep(0.002)
    return value


def commands(face, joint: str) -> list[int]:
    i = face.motors.joints.index(joint)
    return [data[0] for k, data in face.requests_seen if k == i]


def stand_command(robot, **kp_over) -> JointCommand:
    names = robot.joint_names
    q = np.array([robot.default_pose[j] for j in names])
    kp = np.array([kp_over.get(j, robot.stand.kp[j]) for j in names])
    kd = np.array([robot.stand.kd[j] for j in names])
    return JointCommand(q=q, dq=np.zeros(len(q)), kp=kp, kd=kd, tau_ff=np.zeros(len(q)))


def test_start_brings_each_actuator_up_in_order_and_stop_disables(fsa_face, gr1):
    face = fsa_face()
    d = driver_for(face, gr1)
    d.start()
    try:
        c = FsaCommand
        for joint in gr1.joint_names:
            seq = commands(face, joint)
            # discovery (state + error code), clear fault, current mode at zero current, enable
            assert seq[:6] == [c.READ_PVC, c.READ_ERROR, c.CLEAR_FAULT, c.CURRENT_MODE, c.CURRENT_SETPOINT, c.ENABLE], joint
        assert face.enabled.all() and all(m is c.CURRENT_MODE for m in face.mode)
        assert not face.current_a.any()
    finally:
        d.stop()
    assert wait_for(lambda: face.counts["disables"] == 2 * len(gr1.joint_names)) and not face.enabled.any()
    assert d.imu.sock is None and d.transport.sock is None


def test_a_missing_actuator_fails_start_by_name(fsa_face, gr1):
    face = fsa_face()
    mute = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mute.bind(("127.0.0.1", 0))  # takes the datagrams, never answers
    try:
        d = driver_for(face, gr1, discovery_tries=2, actuators={"l_knee_pitch": {"port": mute.getsockname()[1]}})
        with pytest.raises(FsaTransportError, match=r"no state reply from 1 of 32 actuators after 2 tries, bound to "
                           r"127\.0\.0\.1:\d+: l_knee_pitch \(127\.0\.0\.1:\d+: nothing\)$"):
            d.start()
        assert d.imu.sock is None and d.transport.sock is None
        assert not face.enabled.any()
    finally:
        mute.close()


def test_replies_longer_than_13_bytes_are_taken_and_counted(fsa_face, gr1):
    """Firmware that pads its 0x1A reply: Fourier's SDK reads the first 13 bytes, and so does the
    driver (start-up too), counting each such reply."""
    face = fsa_face()
    for j in gr1.joint_names:
        face.inject(j, ["long"] * 4)
    d = driver_for(face, gr1)
    d.start()
    try:
        for _ in range(3):
            s = d.read()
            assert s is not None and np.allclose(s.q, [gr1.default_pose[j] for j in gr1.joint_names], atol=1e-5)
        st_ = d.stats()
        assert st_["trailing"] == 4 * 32 and st_["timeouts"] == 0 and st_["short"] == 0
        assert d.poll_faults() == []
    finally:
        d.stop()


def test_start_says_what_came_instead_of_state_replies(fsa_face, gr1):
    """Every actuator answers with a cut reply: the start-up line says so, per actuator, instead
    of a bare 'no reply'."""
    face = fsa_face()
    for j in gr1.joint_names:
        face.inject(j, ["short"] * 2)
    d = driver_for(face, gr1, discovery_tries=2)
    with pytest.raises(FsaTransportError) as e:
        d.start()
    msg = str(e.value)
    assert msg.startswith("GR-1 FSA: no state reply from 32 of 32 actuators after 2 tries, bound to 127.0.0.1:")
    first = gr1.joint_names[0]
    assert f"{first} (127.0.0.1:" in msg and ": 10-byte reply x2, error code 0)" in msg and "\n" not in msg
    assert not face.enabled.any()


def test_units_direction_offset_and_torque_constant(fsa_face, gr1, make_state):
    robot = dataclasses.replace(gr1, transports=merge(gr1.transports, {"fsa-udp": {"actuators": {
        "l_knee_pitch": {"direction": -1, "offset": 0.1, "torque_constant": 2.0},
        "r_hip_yaw": {"direction": -1, "torque_constant": 0.5}}}}))
    state = make_state(robot, {"l_knee_pitch": 0.7, "r_hip_yaw": -0.3, "waist_yaw": 0.25})
    names = robot.joint_names
    state.dq[names.index("l_knee_pitch")] = 1.5
    state.tau[names.index("l_knee_pitch")] = 12.0
    state.tau[names.index("r_hip_yaw")] = -3.0
    face = fsa_face(robot=robot, state=state)
    knee = names.index("l_knee_pitch")
    pos, vel, cur = struct.unpack(">fff", face._read_reply(knee, False)[1:])
    assert math.isclose(pos, -math.degrees(0.7 - 0.1), rel_tol=1e-6) and math.isclose(vel, -math.degrees(1.5), rel_tol=1e-6)
    assert math.isclose(cur, -12.0 / 2.0, rel_tol=1e-6)
    d = driver_for(face, robot)
    d.start()
    try:
        s = d.read()
        assert s is not None
        assert np.abs(s.q - state.q).max() < 1e-6 and np.abs(s.dq - state.dq).max() < 1e-5
        assert np.abs(s.tau - state.tau).max() < 1e-5
        assert np.allclose(s.imu.quat, [1, 0, 0, 0]) and np.allclose(s.imu.acc, [0, 0, 9.81], atol=1e-5)
    finally:
        d.stop()


def test_v1_position_mode_and_host_damping_in_current_mode(fsa_face, gr1):
    face = fsa_face()
    d = driver_for(face, gr1)
    d.start()
    try:
        names = gr1.joint_names
        cmd = stand_command(gr1, l_knee_pitch=0.0)
        knee, hip = names.index("l_knee_pitch"), names.index("l_hip_pitch")
        cmd.dq[knee], cmd.kd[knee], cmd.tau_ff[knee] = 0.5, 3.0, 2.0
        cmd.dq[hip], cmd.tau_ff[hip] = 0.2, 5.0
        d.read()
        d.write(cmd)
        kt = load_fsa_config(gr1).actuators
        assert wait_for(lambda: face.mode[knee] is FsaCommand.CURRENT_MODE and face.setpoint_deg[hip] != 0.0
                        and all(face.mode[i] is FsaCommand.POSITION_MODE for i in range(len(names)) if i != knee))
        assert math.isclose(face.current_a[knee], (3.0 * (0.5 - 0.0) + 2.0) / kt["l_knee_pitch"].torque_constant, rel_tol=1e-6)
        assert all(face.mode[i] is FsaCommand.POSITION_MODE for i in range(len(names)) if i != knee)
        assert math.isclose(face.setpoint_deg[hip], math.degrees(cmd.q[hip]), rel_tol=1e-6)
        assert math.isclose(face.velocity_dps[hip], math.degrees(0.2), rel_tol=1e-6)
        assert math.isclose(face.current_a[hip], 5.0 / kt["l_hip_pitch"].torque_constant, rel_tol=1e-6)
    finally:
        d.stop()


def test_v2_pd_mode_gains_sent_when_they_change(fsa_face, gr1):
    face = fsa_face(firmware="v2")
    assert face.endpoints["firmware"] == "v2"
    d = driver_for(face, gr1)
    d.start()
    try:
        cmd = stand_command(gr1)
        for _ in range(3):
            d.read()
            d.write(cmd)
        softer = stand_command(gr1, l_hip_roll=100.0)
        d.read()
        d.write(softer)
        assert wait_for(lambda: all(commands(face, j).count(FsaCommand.PD_SETPOINT) == 5 for j in gr1.joint_names))
        names = gr1.joint_names
        assert all(m is FsaCommand.PD_MODE for m in face.mode)
        for joint in ("l_hip_roll", "r_knee_pitch"):
            seq = commands(face, joint)
            assert FsaCommand.READ_PVCT in seq and FsaCommand.READ_PVC not in seq
            gains = seq.count(FsaCommand.PD_GAINS)
            # at start (zero), for the stand gains, and for l_hip_roll's change: not on every tick
            assert gains == (3 if joint == "l_hip_roll" else 2), (joint, gains)
            assert seq.count(FsaCommand.PD_SETPOINT) == 1 + 4
        i = names.index("l_hip_roll")
        assert tuple(face.pd_gains[i]) == (100.0, gr1.stand.kd["l_hip_roll"])
        ankle = names.index("l_ankle_roll")  # the lower ankle motor gets the roll slot's gains, unchanged
        assert tuple(face.pd_gains[ankle]) == (gr1.stand.kp["l_ankle_roll"], gr1.stand.kd["l_ankle_roll"])
    finally:
        d.stop()


def test_bad_replies_counted_and_reported_while_the_tick_goes_on(fsa_face, gr1):
    face = fsa_face()
    d = driver_for(face, gr1, loss_limit=10)
    d.start()
    d.poll_faults()
    try:
        # long: 2 bytes past the 13 of a 0x1A reply, taken as Fourier's SDK takes it; the others are refused
        kinds = ["long", "short", "nan", "garbled", "stranger", "silent"]
        face.inject("l_hip_pitch", kinds)
        hip = gr1.joint_names.index("l_hip_pitch")
        for _ in kinds:
            s = d.read()
            assert s is not None and np.isfinite(s.q).all()  # the others answered; the hip keeps its last value
            assert math.isclose(s.q[hip], gr1.default_pose["l_hip_pitch"], abs_tol=1e-6)
        assert face.pending() == 0
        st_ = d.stats()
        assert (st_["trailing"], st_["short"], st_["nan"], st_["implausible"], st_["unknown_source"]) == (1, 1, 1, 1, 1)
        lost = len(kinds) - 1
        assert st_["timeouts"] == lost and st_["replies"] == (len(kinds) + 1) * 32 - lost  # +1: discovery
        faults = {(f.source, f.kind): f for f in d.poll_faults()}
        for kind in ("short", "nan", "implausible", "timeout"):
            assert ("fsa:l_hip_pitch", kind) in faults, kind
        assert ("fsa:socket", "unknown_source") in faults and faults[("fsa:l_hip_pitch", "timeout")].value == lost
        assert not any(k == "long" for _, k in faults)
        assert "expected 13" in faults[("fsa:l_hip_pitch", "short")].message
        # the last lost tick's line says what came instead of the state: nothing (silent)
        assert faults[("fsa:l_hip_pitch", "timeout")].message.endswith("(nothing from it)")
        assert d.stats()["max_streak"] == lost
        assert not any(f.kind == "timeout_streak" for f in faults.values())  # 5 < loss_limit 10
        assert np.isfinite(d.read().q).all() and d.stats()["timeouts"] == lost  # answering again
    finally:
        d.stop()


def test_consecutive_losses_become_timeout_streak_until_the_actuator_answers(fsa_face, gr1):
    face = fsa_face()
    d = driver_for(face, gr1, loss_limit=3)
    d.start()
    d.poll_faults()
    try:
        face.silence("l_knee_pitch")
        streaks = []
        for _ in range(4):
            d.read()
            streaks.append([f.value for f in d.poll_faults() if f.kind == "timeout_streak"])
        assert streaks == [[], [], [3.0], [4.0]]
        face.speak("l_knee_pitch")
        d.read()
        assert not [f for f in d.poll_faults() if f.kind == "timeout_streak"]
        face.silence("l_knee_pitch")
        d.read()
        assert [f.kind for f in d.poll_faults()] == ["timeout"]  # the count starts again
    finally:
        d.stop()


def test_actuator_error_codes_are_read_periodically_and_reported(fsa_face, gr1):
    face = fsa_face()
    face.error_codes[gr1.joint_names.index("r_elbow_pitch")] = 0x21
    d = driver_for(face, gr1, error_poll_ticks=4)
    d.start()  # discovery reads the error codes once
    try:
        first = [f for f in d.poll_faults() if f.kind == "error_code"]
        assert [(f.source, f.value) for f in first] == [("fsa:r_elbow_pitch", 33.0)] and "0x00000021" in first[0].message
        reads = []
        for _ in range(9):  # error codes asked on the 4th and 8th; an answer may land in the next tick
            d.read()
            reads.append(len([f for f in d.poll_faults() if f.kind == "error_code"]))
        assert sum(reads) == 2 and d.stats()["error_codes"] == {"r_elbow_pitch": 33}
        assert commands(face, "l_hip_roll").count(FsaCommand.READ_ERROR) == 1 + 2
    finally:
        d.stop()


@pytest.mark.parametrize("firmware", ["v1", "v2"])
def test_receive_path_fuzzed(gr1, firmware):
    cfg = dataclasses.replace(load_fsa_config(gr1), firmware=firmware)
    t = FsaTransport(gr1.joint_names, cfg, FaultLog())

    @settings(max_examples=300, deadline=None)
    @given(st.integers(0, 31), st.one_of(st.binary(max_size=40), st.binary(min_size=13, max_size=13),
                                         st.binary(min_size=17, max_size=17), st.binary(min_size=5, max_size=5)),
           st.booleans())
    def feed(i, data, stale):
        t._waiting[i] = True
        t._handle(i, data, stale)
        assert np.isfinite(t.q).all() and np.isfinite(t.dq).all() and np.isfinite(t.tau).all()
        assert abs(t.q[i]) <= math.radians(PLAUSIBLE["position_deg"]) + 1

    feed()
    assert sum(t.counts.values()) > 0

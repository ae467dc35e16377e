"""GR-1 over MIT-mode CAN on python-can virtual buses: motor mode, per-motor ranges, polled and
unpolled state, replies matched by id, bad frames, error frames and bus errors counted and
reported, the packing and the receive path fuzzed."""
from __future__ import annotations

import math
import time

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.base import JointCommand
from pimd.drivers.gr1.can_transport import CanTransport, CanTransportError
from pimd.drivers.gr1.config import load_can_config, merge
from pimd.drivers.gr1.driver import make_can_driver
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.mit_can import pack_command

QUICK = {"stop_damping_s": 0.04, "discovery_timeout_s": 0.1, "reply_timeout_s": 0.02}


def wait_for(pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while not (value := pred()) and time.monotonic() < end:
        time.sleep(0.002)
    return value


@pytest.fixture
def rig(gr1, can_motors, imu_thread):
    """(driver factory, fake motors): ``make(**settings)`` builds a CAN driver on the fake's buses."""
    motors = can_motors()
    imu = imu_thread()

    def make(bus_factory=None, **over):
        return make_can_driver(gr1, merge(motors.endpoints(imu=imu.endpoint()), {**QUICK, **over}), bus_factory)

    return make, motors


def stand_command(robot) -> JointCommand:
    names = robot.joint_names
    q = np.array([robot.default_pose[j] for j in names])
    return JointCommand(q=q, dq=np.zeros(len(q)), kp=np.array([robot.stand.kp[j] for j in names]),
                        kd=np.array([robot.stand.kd[j] for j in names]), tau_ff=np.zeros(len(q)))


def test_start_enters_motor_mode_stop_leaves_it(rig, gr1):
    make, motors = rig
    d = make()
    d.start()
    try:
        assert all(motors.motor_mode.values())
        s = d.read()
        assert s is not None and np.abs(s.q - np.array([gr1.default_pose[j] for j in gr1.joint_names])).max() < 1e-3
    finally:
        d.stop()
    assert wait_for(lambda: not any(motors.motor_mode.values()))
    assert d.transport.workers == [] and d.imu.sock is None


def test_a_silent_motor_fails_start_by_name(rig):
    make, motors = rig
    motors.inject("l_knee_pitch", ["silent"] * 10)
    d = make(discovery_tries=2)
    with pytest.raises(CanTransportError, match=r"from 1 of 32 motors after 2 tries: l_knee_pitch \(can0 id 4: nothing\)$"):
        d.start()
    assert d.transport.workers == [] and d.imu.sock is None


def test_commands_carry_each_motor_models_ranges(rig, gr1):
    make, motors = rig
    d = make()
    d.start()
    try:
        cmd = stand_command(gr1)
        names = gr1.joint_names
        knee, head = names.index("l_knee_pitch"), names.index("head_yaw")
        cmd.q[head], cmd.dq[knee], cmd.tau_ff[knee], cmd.tau_ff[head] = 0.3, 1.2, 40.0, -2.5
        d.read()
        d.write(cmd)
        # knee and head sit on different buses, each served by its own thread: wait for both
        assert wait_for(lambda: all(len(motors.commands[j]) >= 2 for j in ("head_yaw", "l_knee_pitch")))
        cfg = load_can_config(gr1)
        for joint, i in (("l_knee_pitch", knee), ("head_yaw", head)):
            got = motors.commands[joint][-1]
            mdl = cfg.models[cfg.motors[joint].model]
            step = {f: (getattr(mdl, f)[1] - getattr(mdl, f)[0]) / ((1 << (16 if f == "position" else 12)) - 1)
                    for f in ("position", "velocity", "kp", "kd", "torque")}
            assert abs(got.position - cmd.q[i]) <= step["position"] and abs(got.velocity - cmd.dq[i]) <= step["velocity"]
            assert abs(got.kp - cmd.kp[i]) <= step["kp"] and abs(got.kd - cmd.kd[i]) <= step["kd"]
            assert abs(got.torque - cmd.tau_ff[i]) <= step["torque"]
        assert d.stats()["command_clamped"] == 0
    finally:
        d.stop()


@pytest.mark.parametrize("poll", [True, False])
def test_polled_state_costs_a_frame_per_motor_per_tick(rig, gr1, poll):
    make, motors = rig
    d = make(poll=poll)
    d.start()
    try:
        cmd = stand_command(gr1)
        for _ in range(5):
            assert d.read() is not None
            d.write(cmd)
        expected = 10 if poll else 1 + 5  # unpolled: the first tick has no command to answer, so it polls
        assert wait_for(lambda: len(motors.commands["r_wrist_roll"]) >= expected)
        time.sleep(0.05)
        assert len(motors.commands["r_wrist_roll"]) == expected
        st_ = d.stats()
        assert st_["timeouts"] == 0 and st_["replies"] >= 5 * 32
    finally:
        d.stop()


def test_replies_matched_by_id_bad_frames_counted_and_reported(rig, gr1):
    make, motors = rig
    d = make(loss_limit=10, poll=False)
    d.start()
    d.poll_faults()
    try:
        cmd = stand_command(gr1)
        d.read()  # no command yet: this one polls
        assert wait_for(lambda: len(motors.commands["l_hip_pitch"]) == 1)  # the poll is answered
        kinds = ["wrong_id", "short", "long", "error_frame", "silent"]
        motors.inject("l_hip_pitch", kinds)  # the answers to the next five commands
        for _ in kinds:
            d.write(cmd)
            assert d.read() is not None
        st_ = d.stats()
        assert (st_["unknown_id"], st_["short"], st_["long"], st_["error_frames"]) == (1, 1, 1, 1)
        assert st_["timeouts"] == len(kinds) and st_["bus_errors"] == 0
        faults = {(f.source, f.kind): f for f in d.poll_faults()}
        assert {("can:can0", "unknown_id"), ("can:l_hip_pitch", "short"), ("can:l_hip_pitch", "long"),
                ("can:can0", "error_frame"), ("can:l_hip_pitch", "timeout")} <= set(faults)
        assert "names motor 200" in faults[("can:can0", "unknown_id")].message
        assert faults[("can:l_hip_pitch", "timeout")].value == len(kinds)
        # the last lost tick's line (silent): nothing from the motor; the others said what came instead
        assert faults[("can:l_hip_pitch", "timeout")].message.endswith("ms (nothing from it)")
        assert not any(k == "timeout_streak" for _, k in faults)
    finally:
        d.stop()


def test_start_says_what_came_instead_of_answers(rig):
    """Every answer of one motor cut short, and a stranger's frames on its bus: the start-up line
    names both, not a bare 'no answer'."""
    make, motors = rig
    motors.inject("l_knee_pitch", ["short", "wrong_id"])  # one answer per try
    d = make(discovery_tries=2)
    with pytest.raises(CanTransportError) as e:
        d.start()
    msg = str(e.value)
    assert "from 1 of 32 motors after 2 tries: l_knee_pitch (can0 id 4: 4-byte reply)" in msg
    assert msg.endswith("; on can0: frame naming motor 200") and "\n" not in msg


def test_the_inbox_holds_what_the_bus_carries_in_a_tick(rig, gr1):
    """A node babbling between two ticks: the inbox keeps what a 1 Mbit/s bus carries in 20 ms (160
    frames), the rest is dropped, counted and reported, and the next tick reads the motors."""
    from pimd.drivers.gr1.can_transport import inbox_limit

    assert inbox_limit(1_000_000) == 160 and inbox_limit(500_000) == 80
    make, motors = rig
    d = make()
    d.start()
    d.poll_faults()
    babbler = can.Bus(interface="virtual", channel=motors.channels["can0"])
    try:
        worker = d.transport.workers[0]
        for k in range(1000):  # frames naming no motor
            babbler.send(can.Message(arbitration_id=0x700, data=bytes((250, k & 0xFF)), is_extended_id=False))
        assert wait_for(lambda: len(worker.inbox) + worker.dropped >= 1000)
        assert len(worker.inbox) == 160 and worker.dropped == 840
        assert d.read() is not None
        faults = {(f.source, f.kind): f for f in d.poll_faults()}
        assert faults[("can:can0", "inbox_overflow")].value == 840 and "160" in faults[("can:can0", "inbox_overflow")].message
        st_ = d.stats()
        assert st_["inbox_dropped"] == 840 and st_["unknown_id"] == 160 and st_["timeouts"] == 0
        assert d.read() is not None and d.stats()["inbox_dropped"] == 840  # reported once
    finally:
        babbler.shutdown()
        d.stop()


class FailingBus:
    """A python-can bus that fails every send after ``ok`` of them, like a bus gone off."""

    def __init__(self, ok: int, **kw):
        self.bus = can.Bus(**kw)
        self.ok = ok

    def send(self, msg, timeout=None):
        if self.ok <= 0:
            raise can.CanOperationError("Transmit buffer full (bus off)")
        self.ok -= 1
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def fileno(self):
        raise NotImplementedError

    def shutdown(self):
        self.bus.shutdown()


def test_bus_errors_are_reported_as_bus_error(rig, gr1):
    make, motors = rig
    made = []

    def factory(**kw):
        made.append(FailingBus(ok=1000 if kw["channel"].endswith("can1") else 40, **kw))
        return made[-1]

    d = make(bus_factory=factory, loss_limit=3)
    d.start()  # enter motor mode: 6 frames on can0
    d.poll_faults()
    try:
        cmd = stand_command(gr1)
        for _ in range(8):
            d.read()
            d.write(cmd)
        faults = d.poll_faults()
        errors = [f for f in faults if f.kind == "bus_error"]
        assert errors and {f.source for f in errors} == {"can:can0", "can:can2", "can:can3"}
        assert "bus off" in errors[0].message
        streaks = {f.source for f in faults if f.kind == "timeout_streak"}
        assert "can:l_knee_pitch" in streaks and "can:r_knee_pitch" not in streaks  # can1 still works
    finally:
        d.stop()


def test_values_beyond_the_ranges_are_clamped_and_reported(rig, gr1):
    make, motors = rig
    d = make()
    d.start()
    d.poll_faults()
    try:
        cmd = stand_command(gr1)
        cmd.kp[gr1.joint_names.index("l_knee_pitch")] = 2000.0  # the large model's kp range ends at 1500
        d.read()
        d.write(cmd)
        faults = [f for f in d.poll_faults() if f.kind == "command_clamped"]
        assert [f.source for f in faults] == ["can:l_knee_pitch"]
        assert wait_for(lambda: motors.commands["l_knee_pitch"] and motors.commands["l_knee_pitch"][-1].kp == 1500.0)
    finally:
        d.stop()


def test_zeroing_is_explicit(rig):
    make, motors = rig
    d = make()
    d.start()
    try:
        assert motors.zeroed == []
        d.transport.zero(["l_ankle_pitch", "r_ankle_pitch"])
        assert wait_for(lambda: sorted(motors.zeroed) == ["l_ankle_pitch", "r_ankle_pitch"])
    finally:
        d.stop()


@pytest.fixture(scope="module")
def bare_transport():
    from pimd.robot_config import load_robot_config

    robot = load_robot_config("gr1")
    cfg = load_can_config(robot)
    ranges = [cfg.models[cfg.motors[j].model].ranges() for j in robot.joint_names]
    return ranges, CanTransport(robot.joint_names, cfg, FaultLog())


finite = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 31), finite, finite, st.floats(-10, 3000), st.floats(-1, 80), finite)
def test_frames_packed_all_at_once_equal_pack_command(bare_transport, i, p, v, kp, kd, t):
    ranges, tr = bare_transport
    n = tr.n
    q, dq, kps, kds, tau = (np.full(n, x) for x in (p, v, kp, kd, t))
    frames, beyond = tr.command_frames(q, dq, kps, kds, tau)
    r = ranges[i]
    assert frames[i] == pack_command(r, p, v, kp, kd, t)
    inside = (r.position[0] <= p <= r.position[1] and r.velocity[0] <= v <= r.velocity[1] and r.kp[0] <= kp <= r.kp[1]
              and r.kd[0] <= kd <= r.kd[1] and r.torque[0] <= t <= r.torque[1])
    assert bool(beyond[i]) == (not inside)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 3), st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans(), st.booleans(), st.booleans())
def test_receive_path_fuzzed(bare_transport, b, can_id, data, error, remote, stale):
    _, tr = bare_transport
    tr._waiting[:] = True
    msg = can.Message(arbitration_id=can_id, data=b"" if remote else data, is_error_frame=error, is_remote_frame=remote,
                      dlc=len(data), is_extended_id=False)
    tr._handle(b, msg, stale)
    assert np.isfinite(tr.q).all() and np.isfinite(tr.dq).all() and np.isfinite(tr.tau).all()
    assert all(isinstance(v, int) for v in tr.counts.values())
    assert math.isfinite(float(np.abs(tr.q).max()))

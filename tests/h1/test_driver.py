"""H1Driver: mapping by name, IMU frame, take-over, counters, faults; real zenoh on loopback."""
from __future__ import annotations

import json
import logging
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.base import JointCommand
from pimd.drivers.h1.cdr import LOWSTATE_SIZE, POS_STOP_F, VEL_STOP_F, LowState, decode_lowcmd, encode_lowstate
from pimd.drivers.h1.driver import H1_MOTOR_SLOTS, H1Driver, H1ZenohConfig
from pimd.drivers.h1.remote import BUTTONS, ModeRequest
from pimd.errors import ConfigError
from pimd.typed_config import from_dict

WAIT_S = 5.0  # upper bound for anything to cross loopback; tests never wait on time otherwise


def wait_for(pred, timeout: float = WAIT_S, step=None):
    """Poll ``pred`` until truthy (returned) or ``timeout`` (returns the last value)."""
    end = time.monotonic() + timeout
    while True:
        if step is not None:
            step()
        value = pred()
        if value or time.monotonic() > end:
            return value
        time.sleep(0.005)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lowstate(tick: int = 1, waist: float = 0.0, waist_rate: float = 0.0, quat=(1.0, 0.0, 0.0, 0.0), gyro=(0.0, 0.0, 0.0),
             acc=(0.0, 0.0, 9.81), buttons: int = 0) -> LowState:
    s = LowState.zeros()
    s.tick = tick
    slots = np.arange(20)
    s.motor.q[:] = 0.01 * slots + 0.001
    s.motor.dq[:] = -0.02 * slots
    s.motor.tau_est[:] = 0.5 * slots
    s.motor.q[6], s.motor.dq[6] = waist, waist_rate  # torso_joint
    s.imu.quaternion[:], s.imu.gyroscope[:], s.imu.accelerometer[:] = quat, gyro, acc
    remote = bytearray(40)
    struct.pack_into("<H", remote, 2, buttons)
    s.wireless_remote = bytes(remote)
    return s


def rot(quat) -> np.ndarray:
    w, x, y, z = quat
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def crc_bitwise(words) -> int:
    crc = 0xFFFFFFFF
    for word in words:
        for b in range(31, -1, -1):
            crc = ((crc << 1) ^ 0x04C11DB7 if crc & 0x80000000 else crc << 1) & 0xFFFFFFFF
            if word >> b & 1:
                crc ^= 0x04C11DB7
    return crc


# ------------------------------------------------------------------ config and slots
def test_config_from_dict_and_errors():
    cfg = from_dict(H1ZenohConfig, {"mode": "client", "connect": ["tcp/127.0.0.1:7447"], "key_prefix": "h1/"}, "h1.yaml")
    assert (cfg.lowstate_key, cfg.lowcmd_key) == ("h1/rt/lowstate", "h1/rt/lowcmd")
    for ep in ("tcp/[::1]:7447", "udp/192.168.123.161:7447#iface=eth0", "tls/robot-pc.local:7447"):
        assert from_dict(H1ZenohConfig, {"connect": [ep]}, "h1.yaml").connect == (ep,)
    default = H1ZenohConfig()
    assert default.multicast_scouting is False and default.connect == ("tcp/127.0.0.1:7447",) and default.listen == ()
    bad = [
        ({"mode": "router"}, "field 'mode': value 'router' is not one of"),
        ({"key_prefix": "h1"}, "field 'key_prefix': 'h1' must be empty or 'scope/'"),
        ({"key_prefix": "h1/*/"}, "key_prefix"),
        ({"connect": ["127.0.0.1:7447"]}, "endpoint '127.0.0.1:7447' is not '<tcp|tls|udp|quic>/<host>:<port>'"),
        # zenoh opens these and never connects: the daemon waited on stale state with no word of the typo
        ({"connect": ["tcp/127.0.0.1"]}, "endpoint 'tcp/127.0.0.1' is not"),
        ({"connect": ["tcp/127.0.0.1:notaport"]}, "endpoint 'tcp/127.0.0.1:notaport' is not"),
        ({"connect": ["tcp/127.0.0.1:74470"]}, "endpoint 'tcp/127.0.0.1:74470' is not"),
        ({"mode": "client", "listen": ["tcp/127.0.0.1:0"]}, "a client cannot listen"),
        ({"connect": [], "listen": []}, "could never be reached"),
        ({"state_timeout_s": 0}, "field 'state_timeout_s': 0.0 must be a finite number > 0"),
        ({"motor_mode": 300}, "motor_mode"),
        ({"remote": {"deadzone": 2}}, "field 'remote.deadzone'"),
        ({"bogus": 1}, "field 'bogus': unknown key"),
    ]
    for data, msg in bad:
        with pytest.raises(ConfigError, match=msg):
            from_dict(H1ZenohConfig, data, "h1.yaml")


def test_slot_validation():
    with pytest.raises(ConfigError, match="expected 20 entries"):
        H1Driver(H1_MOTOR_SLOTS[:19])
    twice = list(H1_MOTOR_SLOTS)
    twice[9] = "left_knee_joint"
    with pytest.raises(ConfigError, match="motor slot 9: joint 'left_knee_joint' appears twice"):
        H1Driver(twice)
    no_waist = [None if n == "torso_joint" else n for n in H1_MOTOR_SLOTS]
    with pytest.raises(ConfigError, match="'torso_joint' missing"):
        H1Driver(no_waist)
    with pytest.raises(ConfigError, match="state_timeout_s"):
        H1Driver(config=H1ZenohConfig(state_timeout_s=-1.0))


# ------------------------------------------------------------------ state path (no transport)
def test_mapping_by_name_take_over_and_read_once():
    d = H1Driver()
    assert len(d.joint_names) == 19 and "torso_joint" in d.joint_names
    d.ingest_lowstate(encode_lowstate(lowstate(tick=0)), 1.0)
    assert d.read() is None and d.stats()["tick_zero"] == 1  # robot not ready
    d.ingest_lowstate(encode_lowstate(lowstate(tick=7)), 2.0)
    s = d.read()
    assert s is not None and s.seq == 7 and s.stamp == 2.0
    for name in d.joint_names:
        slot = H1_MOTOR_SLOTS.index(name)
        j = d.joint_names.index(name)
        expect_q = 0.0 if name == "torso_joint" else 0.01 * slot + 0.001
        assert s.q[j] == pytest.approx(expect_q, abs=1e-7)
        assert s.tau[j] == pytest.approx(0.5 * slot)
    assert s.q.dtype == np.float64 and s.q.shape == (19,)
    assert d.read() is None  # nothing new since
    full = d.lowstate()  # decoded on demand, once
    assert full.tick == 7 and full.motor.q[10] == np.float32(0.101) and d.lowstate() is full


def test_custom_slot_list():
    slots = [None] * 20
    slots[3], slots[6], slots[19] = "a_joint", "torso_joint", "b_joint"
    d = H1Driver(slots)
    assert d.joint_names == ("a_joint", "torso_joint", "b_joint")
    d.ingest_lowstate(encode_lowstate(lowstate(tick=1)), 0.0)
    np.testing.assert_allclose(d.read().dq, [-0.06, 0.0, -0.38], atol=1e-6)


@pytest.mark.parametrize("waist, rate", [(0.0, 0.0), (0.7, 0.3), (-2.0, -1.5)])
def test_imu_moved_to_pelvis(waist, rate):
    rng = np.random.default_rng(abs(int(waist * 10)) + 5)
    q_t = rng.normal(size=4)
    q_t /= np.linalg.norm(q_t)
    gyro_t, acc_t = rng.normal(size=3), rng.normal(size=3) + (0, 0, 9.81)
    d = H1Driver()
    d.ingest_lowstate(encode_lowstate(lowstate(1, waist, rate, q_t, gyro_t, acc_t)), 0.0)
    imu = d.read().imu
    assert np.linalg.norm(imu.quat) == pytest.approx(1.0)
    np.testing.assert_allclose(rot(imu.quat), rot(q_t) @ rz(waist).T, atol=1e-6)
    # body rates: torso = pelvis + waist rate about the shared z axis, seen in the torso frame
    np.testing.assert_allclose(rz(waist).T @ imu.gyro + (0, 0, rate), gyro_t, atol=1e-5)
    np.testing.assert_allclose(rz(waist).T @ imu.acc, acc_t, atol=1e-5)


def test_level_pelvis_with_turned_waist():
    a = 0.9
    torso = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))  # torso yawed by the waist only
    d = H1Driver()
    d.ingest_lowstate(encode_lowstate(lowstate(1, a, 0.4, torso, gyro=(0, 0, 0.4))), 0.0)
    imu = d.read().imu
    np.testing.assert_allclose(abs(imu.quat[0]), 1.0, atol=1e-6)
    np.testing.assert_allclose(imu.gyro, 0.0, atol=1e-6)


def test_tick_gaps_late_and_resync():
    d = H1Driver()
    for tick in (10, 12, 14, 20, 20, 16, 22):  # step 2: 20 hides two samples; 20 again and 16 are late
        d.ingest_lowstate(encode_lowstate(lowstate(tick)), 0.0)
    st_ = d.stats()
    assert (st_["tick_step"], st_["dropped"], st_["late"], st_["accepted"], st_["last_tick"]) == (2, 2, 2, 5, 22)
    for tick in range(1, 11):  # the robot restarted its counter
        d.ingest_lowstate(encode_lowstate(lowstate(tick)), 0.0)
    st_ = d.stats()
    assert st_["resyncs"] == 1 and st_["last_tick"] == 10
    assert any(f.kind == "tick_resync" for f in d.poll_faults())
    d = H1Driver()
    for tick in (0xFFFFFFFD, 0xFFFFFFFF, 1):  # the u32 counter wraps: still one step of 2 each
        d.ingest_lowstate(encode_lowstate(lowstate(tick)), 0.0)
    st_ = d.stats()
    assert (st_["accepted"], st_["dropped"], st_["late"], st_["last_tick"]) == (3, 0, 0, 1)


def test_rejections_counted_by_reason_and_reported():
    d = H1Driver(config=H1ZenohConfig(check_state_crc=True))
    good = encode_lowstate(lowstate(tick=3))
    bad_crc = bytearray(good)
    bad_crc[100] ^= 0x40
    nan_q = lowstate(tick=4)
    nan_q.motor.q[11] = np.nan
    zero_quat = lowstate(tick=5, quat=(0.0, 0.0, 0.0, 0.0))
    samples = [good[:-10], good + b"\0\0\0\0", b"\x01\x00\x00\x00" + good[4:], bytes(bad_crc), b"garbage",
               encode_lowstate(nan_q), encode_lowstate(zero_quat), good]
    for p in samples:
        d.ingest_lowstate(p, 0.0)
    st_ = d.stats()
    assert st_["received"] == 8 and st_["accepted"] == 1
    # garbage fails on its first bytes already: a header problem
    assert st_["rejected"] == {"truncated": 1, "oversize": 1, "header": 2, "crc": 1, "decode": 2, "internal": 0}
    faults = {f.kind: f for f in d.poll_faults()}
    assert {k: faults[k].value for k in ("truncated", "oversize", "header", "crc", "decode")} == {
        "truncated": 1.0, "oversize": 1.0, "header": 2.0, "crc": 1.0, "decode": 2.0}
    assert all(f.source == "h1:lowstate" for f in faults.values())
    assert "expected 1180" in faults["truncated"].message and "67 61 72 62" in faults["header"].message
    assert "norm 0.0" in faults["decode"].message  # the last decode problem
    assert d.read().seq == 3
    assert [f for f in d.poll_faults() if f.kind != "stale"] == []  # drained


@settings(max_examples=150, deadline=None, database=None)
@given(st.one_of(st.binary(max_size=1300), st.binary(min_size=LOWSTATE_SIZE - 4, max_size=LOWSTATE_SIZE - 4).map(lambda b: b"\x00\x01\x00\x00" + b)))
def test_fuzz_ingest_never_raises(payload):
    d = H1Driver()
    d.ingest_lowstate(payload, 0.0)
    st_ = d.stats()
    assert st_["received"] == 1 and st_["accepted"] + st_["tick_zero"] + sum(st_["rejected"].values()) == 1
    s = d.read()
    if s is not None:
        assert np.isfinite(s.q).all() and np.isfinite(s.imu.quat).all() and np.isfinite(s.imu.gyro).all()


def test_remote_as_operator_input():
    d = H1Driver()
    assert d.remote() is None and d.poll_mode_request() is None and d.velocity_command() == (0.0, 0.0, 0.0)
    start, select, a = 1 << BUTTONS["start"], 1 << BUTTONS["select"], 1 << BUTTONS["A"]
    for tick, buttons in enumerate((0, start, start, 0), start=1):
        d.ingest_lowstate(encode_lowstate(lowstate(tick, buttons=buttons)), 0.0)
    assert d.remote().buttons == 0 and d.poll_mode_request() is ModeRequest.STAND
    assert d.poll_mode_request() is None
    for tick, buttons in enumerate((select, 0, a), start=5):  # damp is not overwritten by a later walk
        d.ingest_lowstate(encode_lowstate(lowstate(tick, buttons=buttons)), 0.0)
    assert d.poll_mode_request() is ModeRequest.DAMP
    s = lowstate(9)
    raw = bytearray(s.wireless_remote)
    struct.pack_into("<f", raw, 20, 1.0)  # ly: full forward
    s.wireless_remote = bytes(raw)
    d.ingest_lowstate(encode_lowstate(s), time.monotonic())
    vx, vy, wz = d.velocity_command()
    assert vx == pytest.approx(d.config.remote.max_vx) and vy == 0.0 and wz == 0.0


def test_poll_operator_requests_and_velocity_changes_only():
    d = H1Driver()
    start = 1 << BUTTONS["start"]
    d.ingest_lowstate(encode_lowstate(lowstate(1, buttons=start)), time.monotonic())
    assert d.poll_operator() == []  # held when the daemon connected: no request; sticks at rest: nothing
    d.ingest_lowstate(encode_lowstate(lowstate(2)), time.monotonic())
    d.ingest_lowstate(encode_lowstate(lowstate(3, buttons=start)), time.monotonic())
    assert d.poll_operator() == [("request", "stand")]
    s = lowstate(4)
    raw = bytearray(s.wireless_remote)
    struct.pack_into("<f", raw, 20, 1.0)  # ly: full forward
    s.wireless_remote = bytes(raw)
    d.ingest_lowstate(encode_lowstate(s), time.monotonic())
    assert d.poll_operator() == [("velocity", (d.config.remote.max_vx, 0.0, 0.0))]
    assert d.poll_operator() == []  # unchanged
    d.ingest_lowstate(encode_lowstate(lowstate(5)), time.monotonic())
    assert d.poll_operator() == [("velocity", (0.0, 0.0, 0.0))]


def test_write_before_start_is_a_fault_not_an_exception():
    d = H1Driver()
    d.write(JointCommand.damping(19, 1.0))
    assert [f.kind for f in d.poll_faults()] == ["publish"] and d.stats()["publish_errors"] == 1


# ------------------------------------------------------------------ real zenoh on loopback
class Robot:
    """Stands in for zenoh-bridge-dds: listens on loopback, publishes lowstate, collects lowcmd."""

    def __init__(self, prefix: str = ""):
        self.port = free_port()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        conf.insert_json5("connect/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.pub = self.session.declare_publisher(f"{prefix}rt/lowstate")
        self.cmds: list[bytes] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(f"{prefix}rt/lowcmd", self._on_cmd)

    def _on_cmd(self, sample):
        with self.lock:
            self.cmds.append(sample.payload.to_bytes())

    def commands(self) -> list[bytes]:
        with self.lock:
            return list(self.cmds)

    def config(self, **kw) -> H1ZenohConfig:
        kw.setdefault("stop_damping_s", 0.0)  # one damping command on stop unless a test asks for more
        return H1ZenohConfig(connect=(f"tcp/127.0.0.1:{self.port}",), key_prefix="robot7/", **kw)

    def close(self):
        self.session.close()


@pytest.fixture
def robot():
    r = Robot("robot7/")
    yield r
    r.close()


@pytest.fixture
def driver_for(robot):
    made = []

    def make(**kw):
        d = H1Driver(H1_MOTOR_SLOTS, robot.config(**kw))
        d.start()
        made.append(d)
        return d

    yield make
    for d in made:
        d.stop()


def first_state(robot, d, tick=1):
    return wait_for(d.read, step=lambda: robot.pub.put(encode_lowstate(lowstate(tick))))


def test_loopback_state_in_command_out(robot, driver_for):
    d = driver_for()
    s = first_state(robot, d)
    assert s is not None and s.seq == 1
    assert s.q[d.joint_names.index("left_ankle_joint")] == pytest.approx(0.101, abs=1e-7)  # slot 10
    n = len(d.joint_names)
    by_name = {name: 0.05 * (k + 1) for k, name in enumerate(sorted(d.joint_names))}
    cmd = JointCommand(
        q=np.array([by_name[j] for j in d.joint_names]), dq=np.full(n, 0.1), kp=np.full(n, 60.0),
        kd=np.full(n, 2.0), tau_ff=np.full(n, -1.0),
    )
    cmds = wait_for(robot.commands, step=lambda: d.write(cmd))
    assert cmds
    wire = cmds[-1]
    m = decode_lowcmd(wire)  # raises on a bad CRC
    c = wire[4:26] + b"\0\0" + wire[26:27] + b"\0\0\0" + wire[28:808]
    assert struct.unpack_from("<I", wire, 808)[0] == crc_bitwise(struct.unpack("<202I", c))
    assert m.head == b"\xfe\xef" and m.level_flag == 0xFF and m.gpio == 0
    for name, q in by_name.items():
        slot = H1_MOTOR_SLOTS.index(name)
        assert m.q[slot] == np.float32(q)
        assert (m.dq[slot], m.kp[slot], m.kd[slot], m.tau[slot]) == (np.float32(0.1), 60.0, 2.0, -1.0)
        assert m.mode[slot] == (0x01 if slot >= 10 else 0x0A)
    assert (m.q[9], m.dq[9], m.kp[9], m.kd[9], m.tau[9]) == (np.float32(POS_STOP_F), VEL_STOP_F, 0.0, 0.0, 0.0)
    assert d.stats()["sent"] >= 1


def test_loopback_rejects_malformed_samples(robot, driver_for):
    d = driver_for(check_state_crc=True)
    assert first_state(robot, d) is not None
    good = encode_lowstate(lowstate(tick=2))
    bad_crc = bytearray(good)
    bad_crc[4 + 80] ^= 1
    for p in (good[:500], b"\x00\x00\x00\x00" + good[4:], bytes(bad_crc), b"\xff" * 33, good):
        robot.pub.put(p)
    # delivery is ordered: once tick 2 is in, the bad ones before it were seen (extra tick-1
    # samples from first_state may still arrive: they count as late, not rejected)
    assert wait_for(lambda: d.stats()["last_tick"] == 2)
    st_ = d.stats()
    assert st_["rejected"]["truncated"] == 1 and st_["rejected"]["header"] == 2 and st_["rejected"]["crc"] == 1
    kinds = {f.kind for f in d.poll_faults()}
    assert {"truncated", "header", "crc"} <= kinds
    assert d.read().seq == 2


def test_loopback_stale_when_robot_goes_quiet(robot, driver_for):
    d = driver_for(state_timeout_s=0.05)
    assert first_state(robot, d) is not None
    stale = wait_for(lambda: [f for f in d.poll_faults() if f.kind == "stale"])
    assert stale and stale[0].source == "h1:lowstate" and stale[0].value > 0.05
    assert "no valid rt/lowstate for" in stale[0].message


def test_loopback_stale_before_any_sample(robot, driver_for):
    d = driver_for(state_timeout_s=0.05)
    stale = wait_for(lambda: [f for f in d.poll_faults() if f.kind == "stale"])
    assert stale and "yet" in stale[0].message


def test_loopback_bad_command_becomes_damping(robot, driver_for):
    d = driver_for()
    assert first_state(robot, d) is not None
    n = len(d.joint_names)
    cmd = JointCommand(q=np.full(n, np.nan), dq=np.zeros(n), kp=np.full(n, 50.0), kd=np.ones(n), tau_ff=np.zeros(n))
    cmds = wait_for(robot.commands, step=lambda: d.write(cmd))
    m = decode_lowcmd(cmds[-1])
    used = [i for i, name in enumerate(H1_MOTOR_SLOTS) if name]
    assert (m.kp[used] == 0).all() and (m.kd[used] == 8.0).all()
    assert any(f.kind == "bad_command" and f.source == "h1:lowcmd" for f in d.poll_faults())
    d.write(JointCommand(q=np.zeros(3), dq=np.zeros(3), kp=np.zeros(3), kd=np.zeros(3), tau_ff=np.zeros(3)))
    d.write(JointCommand(q=[0.0] * n, dq=[[1.0, 2.0]] * n, kp=8.0, kd=None, tau_ff="x"))  # ragged, not numbers
    assert d.stats()["bad_commands"] >= 3


def test_loopback_command_beyond_float32_becomes_damping(robot, driver_for):
    """MotorCmd_'s q, dq, tau, kp, kd are f32 on the wire (facts): a float64 that is finite but
    beyond f32's largest (3.4028235e38, IEEE 754) would reach the motor as inf."""
    d = driver_for()
    assert first_state(robot, d) is not None
    n = len(d.joint_names)
    cmd = JointCommand(q=np.zeros(n), dq=np.zeros(n), kp=np.full(n, 1e39), kd=np.ones(n), tau_ff=np.full(n, -1e300))
    cmds = wait_for(robot.commands, step=lambda: d.write(cmd))
    body = cmds[-1][4:]
    used = [i for i, name in enumerate(H1_MOTOR_SLOTS) if name]
    for i in used:  # motor i's tau, kp, kd at body 32 + 36i, 36 + 36i, 40 + 36i; damping is kp 0, kd 8
        assert struct.unpack_from("<3f", body, 32 + 36 * i) == (0.0, 0.0, 8.0)
    assert any(f.kind == "bad_command" and f.source == "h1:lowcmd" for f in d.poll_faults())


def test_stop_sends_nothing_to_a_robot_never_heard(robot, caplog):
    """The take-over rule holds to the end: another controller may hold the robot."""
    d = H1Driver(H1_MOTOR_SLOTS, robot.config(stop_damping_s=0.1, stop_period_s=0.02))
    d.start()
    with caplog.at_level(logging.WARNING, logger="pimd.drivers.h1"):
        d.stop()
    assert d.stats()["sent"] == 0
    assert "H1 never sent a valid rt/lowstate: no exit damping sent" in caplog.text
    time.sleep(0.1)
    assert robot.commands() == []


def test_stop_keeps_damping_up_then_closes(robot):
    d = H1Driver(H1_MOTOR_SLOTS, robot.config(stop_damping_s=0.1, stop_period_s=0.02))
    d.start()
    assert first_state(robot, d) is not None
    n = len(d.joint_names)
    walk = JointCommand(q=np.zeros(n), dq=np.zeros(n), kp=np.full(n, 100.0), kd=np.full(n, 2.0), tau_ff=np.zeros(n))
    assert wait_for(robot.commands, step=lambda: d.write(walk))
    sent = d.stats()["sent"]
    d.stop()
    assert d.stats()["sent"] - sent == 6  # 0.1 s every 0.02 s: kept up, not sent once
    used = [i for i, name in enumerate(H1_MOTOR_SLOTS) if name]

    def damping_received():
        gains = [decode_lowcmd(w) for w in robot.commands()]
        return [m for m in gains if (m.kp[used] == 0).all() and (m.kd[used] == 8.0).all()]

    assert len(wait_for(lambda: len(damping_received()) >= 6 and damping_received())) >= 2
    assert decode_lowcmd(robot.commands()[-1]).kd[0] == 8.0  # nothing but damping after it
    d.write(walk)  # session closed: a fault, not an exception
    assert any(f.kind == "publish" for f in d.poll_faults())


def test_make_driver_from_robot_config():
    from pimd.drivers.h1.driver import make_driver
    from pimd.robot_config import load_robot_config

    robot = load_robot_config("h1")
    d = make_driver(robot)
    assert d.joint_names == robot.joint_names and d.config.damping_kd == robot.stand.damping_kd
    assert d.config.connect == ("tcp/127.0.0.1:7447",) and d.config.multicast_scouting is False
    d = make_driver(robot, {"robot": "h1", "transport": "zenoh", "connect": ["tcp/127.0.0.1:9"], "key_prefix": "s/"})
    assert d.config.lowcmd_key == "s/rt/lowcmd"
    with pytest.raises(ConfigError, match="endpoints file: field 'key_prefix'"):
        make_driver(robot, {"key_prefix": "no-slash"})

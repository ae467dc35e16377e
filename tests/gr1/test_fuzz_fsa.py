"""Fuzzing the GR-1 FSA receive path over real UDP sockets on loopback: replies from the configured
actuator addresses (random bytes, cut and padded replies, NaN/Inf/huge floats, error codes,
duplicates) and from addresses that are no actuator, plus the emulator IMU link's replies. Rule:
the decoders raise only ProtocolError; the transport never raises, keeps every reading finite and
plausible, and counts each datagram it does not take.

Replies are hand-built from the facts (fourier-gr1.md: big endian, `>Bfff` position/velocity/current
in degrees, deg/s, A; `>Bi` error code), not with the protocol module's encoders."""
from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pimd.drivers.gr1.config import FsaActuatorConfig, FsaTransportConfig
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.fsa_protocol import decode_error_reply, decode_pvc_reply, decode_pvct_reply, decode_request
from pimd.drivers.gr1.fsa_transport import PLAUSIBLE, FsaTransport
from pimd.drivers.gr1.imu import ImuUdpClient, decode_imu_reply, decode_imu_request

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
JOINTS = ("a", "b")
KT = 2.0
DEG = math.pi / 180.0

floats32 = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, 1e4, -1e4 - 1, 0.0]),
                     st.floats(width=32, allow_nan=True, allow_infinity=True))
pvc = st.tuples(st.integers(0, 255), floats32, floats32, floats32).map(lambda v: struct.pack(">Bfff", *v))
pvct = st.tuples(st.integers(0, 255), floats32, floats32, floats32, floats32).map(lambda v: struct.pack(">Bffff", *v))
error = st.tuples(st.integers(0, 255), st.integers(-2**31, 2**31 - 1)).map(lambda v: struct.pack(">Bi", *v))
datagram = st.one_of(st.binary(max_size=40), pvc, pvct, error, st.binary(min_size=129, max_size=300))


class Rig:
    """Two actuators (real sockets on loopback) and a stranger, around one FsaTransport."""

    def __init__(self, firmware: str = "v1"):
        self.socks = []
        for _ in JOINTS:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.socks.append(s)
        self.stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stranger.bind(("127.0.0.1", 0))
        acts = {j: FsaActuatorConfig(ip="127.0.0.1", port=s.getsockname()[1], torque_constant=KT)
                for j, s in zip(JOINTS, self.socks)}
        self.cfg = FsaTransportConfig(actuators=acts, firmware=firmware, error_poll_ticks=1000)
        self.faults = FaultLog()
        self.t = FsaTransport(JOINTS, self.cfg, self.faults)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        self.t.sock = sock  # open()'s discovery and enable are not what is fuzzed here
        self.addr = sock.getsockname()

    def tick(self, from_a: list[bytes], stranger: list[bytes] = ()):
        """One tick: requests out; actuator a sends ``from_a``, the stranger its datagrams, b a good reply."""
        self.t.request_state()
        for s in self.socks:
            while True:
                try:
                    s.recv(64)
                except BlockingIOError:
                    break
        for d in from_a:
            self.socks[0].sendto(d, self.addr)  # loopback delivers before sendto returns
        for d in stranger:
            self.stranger.sendto(d, self.addr)
        self.socks[1].sendto(struct.pack(">Bfff", 0x1A, 10.0, 20.0, 1.0), self.addr)
        self.t.take()
        return self.t.finish()

    def close(self):
        self.t.sock.close()
        for s in (*self.socks, self.stranger):
            s.close()


@pytest.fixture
def rig():
    made = []

    def make(firmware: str = "v1") -> Rig:
        r = Rig(firmware)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def expected_reading(d: bytes, v2: bool):
    """What a reply from actuator a must read as (motor space), or None when it must be refused."""
    if len(d) < (17 if v2 else 13):  # longer: the first bytes are the reply (Fourier's SDK reads 13 of a 0x1A)
        return None
    values = struct.unpack_from(">Bffff" if v2 else ">Bfff", d)[1:]
    if not all(math.isfinite(v) for v in values):
        return None
    if any(abs(v) > limit for v, limit in zip(values, PLAUSIBLE.values())):
        return None
    return values[0] * DEG, values[1] * DEG, values[3] if v2 else values[2] * KT


# ------------------------------------------------------------------------------------- decoders

@FUZZ
@given(st.binary(max_size=40))
def test_decoders_raise_only_protocol_errors(data):
    for decode in (decode_pvc_reply, decode_pvct_reply, decode_error_reply, decode_request, decode_imu_reply,
                   decode_imu_request):
        try:
            out = decode(data)
        except ProtocolError as e:
            assert "\n" not in str(e)
            continue
        if decode in (decode_pvc_reply, decode_pvct_reply):
            assert all(math.isfinite(v) for v in (out.position_deg, out.velocity_dps, out.current_a))


# ------------------------------------------------------------------------------------- transport

@FUZZ
@given(st.lists(datagram, max_size=4), st.lists(datagram, max_size=2), st.sampled_from(["v1", "v2"]))
def test_any_datagrams_leave_finite_plausible_readings_and_are_counted(rig, from_a, stranger, firmware):
    r = rig(firmware)
    v2 = firmware == "v2"
    readings = r.tick(from_a, stranger)
    assert np.isfinite(readings.q).all() and np.isfinite(readings.dq).all() and np.isfinite(readings.tau).all()
    c = r.t.counts
    handled = sum(c[k] for k in ("replies", "late", "short", "nan", "implausible", "error_replies"))
    assert handled == len(from_a) + 1  # + b's reply: a state (v1) or short (v2)
    assert c["unknown_source"] == len(stranger)
    first_good = next((e for d in from_a if (e := expected_reading(d, v2)) is not None), None)
    assert readings.fresh[0] == (first_good is not None)
    if first_good is not None:  # the first good reply of the tick is the reading; later ones are duplicates
        np.testing.assert_allclose((readings.q[0], readings.dq[0], readings.tau[0]), first_good, rtol=1e-12, atol=0)
        # once a has answered, any state-sized datagram of the same tick is a duplicate, whatever it holds
        at = next(k for k, d in enumerate(from_a) if expected_reading(d, v2) is not None)
        assert c["late"] == sum(len(d) >= (17 if v2 else 13) for d in from_a[at + 1:])
        assert c["trailing"] == (len(from_a[at]) > (17 if v2 else 13))  # taken, its trailing bytes counted
    else:
        assert c["trailing"] == 0
    kinds = {f.kind for f in r.faults.drain()}
    assert ("unknown_source" in kinds) == bool(stranger)
    codes = [struct.unpack(">Bi", d)[1] for d in from_a if len(d) == 5]
    assert ("error_code" in kinds) == any(codes)


def test_facts_scales_degrees_and_current(rig):
    """A v1 reply of 90 deg, 180 deg/s, 3 A reads as pi/2 rad, pi rad/s and 3 A x kt."""
    r = rig("v1")
    readings = r.tick([struct.pack(">Bfff", 0x1A, 90.0, 180.0, 3.0)])
    assert readings.fresh[0]
    assert readings.q[0] == pytest.approx(math.pi / 2) and readings.dq[0] == pytest.approx(math.pi)
    assert readings.tau[0] == pytest.approx(3.0 * KT)


def test_a_reply_after_the_deadline_is_not_the_next_ticks_reading(rig):
    r = rig("v1")
    r.tick([])  # a misses this tick
    r.socks[0].sendto(struct.pack(">Bfff", 0x1A, 45.0, 0.0, 0.0), r.addr)  # its late answer
    readings = r.tick([])
    assert not readings.fresh[0] and r.t.counts["late"] == 1
    assert r.t.q[0] == 0.0


# ------------------------------------------------------------------------------------- IMU link

@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=60), st.tuples(st.integers(0, 255), st.integers(0, 3),
       st.lists(floats32, min_size=10, max_size=10)).map(
       lambda v: struct.pack(">BI", v[0], v[1]) + struct.pack(">I10f", 7, *v[2]))), max_size=4), st.booleans())
def test_imu_client_takes_only_finite_unit_quaternion_replies(replies, from_stranger):
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    faults = FaultLog()
    client = ImuUdpClient(*server.getsockname(), faults)
    client.open()
    try:
        client.request()
        _, addr = server.recvfrom(64)
        for d in replies:
            (other if from_stranger else server).sendto(d, addr)
        imu = client.take()
        client.finish()
        if imu is not None:
            assert not from_stranger
            assert np.isfinite(imu.quat).all() and np.isfinite(imu.gyro).all() and np.isfinite(imu.acc).all()
            assert abs(np.linalg.norm(imu.quat) - 1.0) < 1e-9
        c = client.counts
        assert c["replies"] == (imu is not None) and c["timeouts"] == (imu is None)
        if from_stranger:
            assert c["rejected"] == len(replies)
    finally:
        client.close()
        server.close()
        other.close()


# ------------------------------------------------------------------------------------- floods

FLOOD = 3000


def flood(sock: socket.socket, addr, n: int = FLOOD) -> int:
    """Send n small datagrams (as many as the receiver's buffer holds arrive); how many were sent."""
    for _ in range(n):
        sock.sendto(b"\x00" * 13, addr)
    return n


def test_a_flood_from_the_network_cannot_hold_one_take_for_ever(rig):
    """One take() handles a bounded number of datagrams, so a flood (a stranger, or an actuator
    babbling) ends the tick at its deadline instead of keeping the control loop reading; the
    rest is handled by the next calls."""
    r = rig("v1")
    r.t.request_state()
    flood(r.stranger, r.addr)
    r.t.take()
    first = r.t.counts["unknown_source"]
    assert 0 < first <= 64 + 8 * len(JOINTS)
    while r.t.counts["unknown_source"] < FLOOD and r.t.counts["unknown_source"] > first:
        first = r.t.counts["unknown_source"]
        r.t.take()
    r.t.finish()


@pytest.mark.parametrize("who", ["stranger", "imu"])
def test_the_imu_link_handles_a_flood_in_bounded_batches(who):
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    client = ImuUdpClient(*server.getsockname(), FaultLog())
    client.open()
    try:
        client.request()
        _, addr = server.recvfrom(64)
        flood(other if who == "stranger" else server, addr)
        if who == "stranger":
            assert client.take() is None
            assert 0 < client.counts["rejected"] <= 64
        else:
            client.request()  # drops what came after the last deadline: a bounded batch of it
            assert 0 < client.counts["late"] <= 64
    finally:
        client.close()
        server.close()
        other.close()

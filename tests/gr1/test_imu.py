"""GR-1 IMU: the upside-down remap (against rotations built independently here), the emulator's
IMU link over UDP (codec, bad replies counted, fuzzed)."""
from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.base import ImuState
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.imu import (IMU_READ, REPLY_LENGTH, ImuServer, ImuUdpClient, decode_imu_reply, decode_imu_request,
                                  encode_imu_reply, encode_imu_request, reading_upside_down, remap_upside_down)

# The mounting, written independently of the remap's formulas: body vectors v_base = M v_imu
# (a half turn about (1, -1, 0)/sqrt 2); the IMU's reference frame (z up, like the world's) is
# yawed a quarter turn from the one the remap reports in.
M = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
YAW90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

def rot(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (Shepperd)."""
    t = np.trace(r)
    k = int(np.argmax([t, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        w = math.sqrt(1 + t) / 2
        q = (w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w))
    else:
        i, j, l = (k - 1, k % 3, (k + 1) % 3)
        s = math.sqrt(1 + r[i, i] - r[j, j] - r[l, l]) * 2
        v = [0.0, 0.0, 0.0]
        v[i] = s / 4
        v[j] = (r[j, i] + r[i, j]) / s
        v[l] = (r[l, i] + r[i, l]) / s
        q = ((r[l, j] - r[j, l]) / s, *v)
    return np.array(q)


def exp_so3(w: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(w)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if a < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(a) / a * k + (1 - math.cos(a)) / a**2 * k @ k


def imu_reading(r_base: np.ndarray, omega_base: np.ndarray, f_base: np.ndarray):
    """What the upside-down IMU reports for a base orientation, rate (rad/s) and specific force:
    quaternion in (x, y, z, w) order, gyro in deg/s, acceleration in g (the specific force in its
    own frame: still and upright, (0, 0, -1) g, as the facts say)."""
    r_imu = YAW90.T @ r_base @ M
    w, x, y, z = quat(r_imu)
    return (x, y, z, w), np.degrees(M.T @ omega_base), (M.T @ f_base) / 9.81


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return rot(q / np.linalg.norm(q))


def test_remap_formula_literally():
    q = np.array([0.1, 0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    out = remap_upside_down(q, (10.0, 20.0, 30.0), (0.1, 0.2, 0.3))
    assert np.allclose(out.quat, [-q[1], -q[3], -q[2], q[0]])  # (w, x, y, z) of [-q3, -q2, q0, -q1] read as x, y, z, w
    assert np.allclose(out.gyro, np.radians([-20.0, -10.0, -30.0]))
    # the facts' -9.81 [-a1, -a0, -a2] is the gravity vector; ImuState holds the specific force: its negative
    assert np.allclose(out.acc, 9.81 * np.array([-0.2, -0.1, -0.3]))


def test_upright_robot_reads_upright():
    q, g, a = imu_reading(np.eye(3), np.zeros(3), np.array([0.0, 0.0, 9.81]))
    out = remap_upside_down(q, g, a)
    assert np.allclose(-rot(out.quat)[2], [0.0, 0.0, -1.0], atol=1e-12)
    assert np.allclose(out.acc, [0.0, 0.0, 9.81]) and np.allclose(out.gyro, 0.0)
    assert np.allclose(a, [0.0, 0.0, -1.0])  # the facts: still and upright the unit reads (0, 0, -1) g
    x, y, z, w = q
    assert np.allclose(np.abs((w, x, y, z)), (0.0, 0.0, 1.0, 0.0))  # the facts: (0, 0, -1, 0) in wire order, up to sign


def test_reading_upside_down_inverts_the_remap():
    """The emulator's HiPNUC face reports what the unit would: its reading remaps to the state."""
    rng = np.random.default_rng(6)
    for _ in range(50):
        r_base, omega, force = random_rotation(rng), rng.normal(size=3), rng.normal(size=3) * 5
        state = ImuState(quat(r_base), omega, force)
        (w, x, y, z), gyro, acc = reading_upside_down(state)
        back = remap_upside_down((x, y, z, w), gyro, acc)
        assert np.allclose(rot(back.quat), r_base, atol=1e-9)
        assert np.allclose(back.gyro, omega) and np.allclose(back.acc, force)
        q_model, g_model, a_model = imu_reading(r_base, omega, force)  # and agrees with the mounting model here
        assert np.allclose(gyro, g_model) and np.allclose(acc, a_model)
        assert np.allclose(rot((w, x, y, z)), rot((q_model[3], *q_model[:3])), atol=1e-9)
    upright = reading_upside_down(ImuState(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 9.81])))
    assert np.allclose(upright[0], (0.0, 0.0, -1.0, 0.0)) and np.allclose(upright[2], (0.0, 0.0, -1.0))


def test_remap_recovers_base_orientation_rates_and_force():
    rng = np.random.default_rng(4)
    for _ in range(50):
        r_base = random_rotation(rng)
        omega, force = rng.normal(size=3), rng.normal(size=3) * 5
        out = remap_upside_down(*imu_reading(r_base, omega, force))
        assert np.allclose(rot(out.quat), r_base, atol=1e-9)
        assert np.allclose(out.gyro, omega, atol=1e-12) and np.allclose(out.acc, force, atol=1e-12)


def test_remapped_quaternion_turns_at_the_remapped_gyro_rate():
    """Body rates from two remapped quaternions a moment apart equal the remapped gyro: the
    quaternion and gyro figures describe the same mounting."""
    rng = np.random.default_rng(5)
    dt = 1e-4
    for _ in range(20):
        r0 = random_rotation(rng)
        omega_imu = rng.normal(size=3)  # rad/s in the IMU frame
        r1 = r0 @ exp_so3(omega_imu * dt)
        out = []
        for r in (r0, r1):
            w, x, y, z = quat(r)
            out.append(remap_upside_down((x, y, z, w), np.degrees(omega_imu), (0.0, 0.0, 1.0)))
        d = rot(out[0].quat).T @ rot(out[1].quat)
        rate = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / (2 * dt)
        assert np.allclose(rate, out[0].gyro, atol=1e-3)


def test_imu_codec_round_trip_and_refusals():
    imu = ImuState(quat=np.array([0.0, 0.6, 0.0, 0.8]), gyro=np.array([0.1, -0.2, 0.3]), acc=np.array([0.0, 1.0, 9.7]))
    assert encode_imu_request(9) == b"\x51\x00\x00\x00\x09" and decode_imu_request(encode_imu_request(9)) == 9
    with pytest.raises(ProtocolError, match="IMU request"):
        decode_imu_request(b"\x51")
    data = encode_imu_reply(9, 7, imu)
    assert len(data) == REPLY_LENGTH == 49 and data[0] == IMU_READ
    token, seq, back = decode_imu_reply(data)
    assert (token, seq) == (9, 7) and np.allclose(back.quat, imu.quat, atol=1e-7) and np.allclose(back.acc, imu.acc, atol=1e-6)
    with pytest.raises(ProtocolError, match="expected 49 bytes, got 48"):
        decode_imu_reply(data[:-1])
    with pytest.raises(ProtocolError, match="status byte"):
        decode_imu_reply(b"\x1a" + data[1:])
    with pytest.raises(ProtocolError, match="non-finite"):
        decode_imu_reply(data[:13] + struct.pack(">f", math.nan) + data[17:])
    with pytest.raises(ProtocolError, match="norm"):
        decode_imu_reply(encode_imu_reply(1, 1, ImuState(np.array([1.0, 1.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))))
    with pytest.raises(ProtocolError, match="non-finite"):
        encode_imu_reply(1, 1, ImuState(np.array([1.0, 0.0, 0.0, math.inf]), np.zeros(3), np.zeros(3)))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=60), st.binary(min_size=49, max_size=49),
                 st.binary(min_size=48, max_size=48).map(lambda b: b"\x51" + b)))
def test_imu_decoder_fuzzed(data):
    try:
        _, _, imu = decode_imu_reply(data)
    except ProtocolError:
        return
    assert len(data) == 49 and np.isfinite(imu.quat).all() and abs(np.linalg.norm(imu.quat) - 1) < 1e-9


def test_imu_client_counts_bad_replies_late_replies_and_timeouts():
    server = ImuServer()  # serves only when told to, here
    faults = FaultLog()
    client = ImuUdpClient(*server.address, faults)
    client.open()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    sample = ImuState(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 9.81]))
    try:
        def tick(answer=None, from_stranger: bool = False, token_offset: int = 0):
            """One request; ``answer(token)`` builds the reply sent back (None: no reply)."""
            client.request()
            deadline = time.monotonic() + 1.0
            data, addr = None, None
            while data is None and time.monotonic() < deadline:
                try:
                    data, addr = server.sock.recvfrom(64)
                except BlockingIOError:
                    time.sleep(0.001)
            token = decode_imu_request(data)
            if answer is not None:
                (stranger if from_stranger else server.sock).sendto(answer(token + token_offset), addr)
            def refused() -> int:
                return client.counts["rejected"] + client.counts["late"]

            before, got = refused(), None
            end = time.monotonic() + (1.0 if answer is not None else 0.05)
            while got is None and client.waiting and refused() == before and time.monotonic() < end:
                got = client.take()
                time.sleep(0.001)
            client.finish()
            return got

        def good(token):
            return encode_imu_reply(token, 3, sample)

        assert tick(good) is not None
        assert tick(lambda t: good(t)[:-2]) is None
        assert tick(lambda t: good(t)[:17] + struct.pack(">f", math.nan) + good(t)[21:]) is None
        assert tick(good, from_stranger=True) is None and tick(None) is None
        assert tick(good, token_offset=-1) is None  # the answer to the previous request, arriving now
        c = client.counts
        assert c["replies"] == 1 and c["rejected"] == 3 and c["late"] == 1 and c["timeouts"] == 5
        kinds = {(f.source, f.kind) for f in faults.drain()}
        assert kinds == {("gr1:imu", "bad_reply"), ("gr1:imu", "unknown_source"), ("gr1:imu", "timeout")}
        server.set(sample)  # and the server answers requests with their own token
        client.request()
        end = time.monotonic() + 1.0
        got = None
        while got is None and time.monotonic() < end:
            server.serve()
            got = client.take()
            time.sleep(0.001)
        assert got is not None and server.replies == 1
    finally:
        stranger.close()
        client.close()
        server.close()

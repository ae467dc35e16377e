"""Livox SDK2 wire formats: round trips, exact bytes, and bad input raising LivoxDecodeError."""
import struct
import zlib

import numpy as np
import pytest

from pimd.perception import livox


def test_point_packet_exact_bytes():
    pkt = livox.build_point_packet(np.array([[1.0, -2.0, 0.5]]), timestamp=1_000_000_123, time_interval=50,
                                   udp_cnt=7, frame_cnt=3)
    assert len(pkt) == 36 + 14
    assert pkt[0] == 0  # version
    assert struct.unpack_from("<HHHHBBB", pkt, 1) == (50, 50, 1, 7, 3, 1, 0)
    assert pkt[12:24] == bytes(12)
    assert struct.unpack_from("<Q", pkt, 28)[0] == 1_000_000_123
    assert struct.unpack_from("<I", pkt, 24)[0] == zlib.crc32(pkt[28:])
    assert struct.unpack_from("<iiiBB", pkt, 36) == (1000, -2000, 500, 0, 0)


@pytest.mark.parametrize("data_type, tol", [(livox.TYPE_CART_HIGH, 1e-3), (livox.TYPE_CART_LOW, 1e-2),
                                            (livox.TYPE_SPHERICAL, 2e-3)])
def test_point_packet_round_trip(data_type, tol):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-8, 8, (96, 3))
    pkt = livox.build_point_packet(xyz, timestamp=5_000_000, time_interval=4800, udp_cnt=65535, data_type=data_type,
                                   reflectivity=np.arange(96, dtype=np.uint8), tag=np.full(96, 2, dtype=np.uint8))
    p = livox.parse_packet(pkt)
    assert isinstance(p, livox.PointPacket)
    assert p.header.dot_num == 96 and p.header.data_type == data_type and p.header.udp_cnt == 65535
    np.testing.assert_allclose(p.xyz, xyz, atol=tol * 1.01 * (4 if data_type == livox.TYPE_SPHERICAL else 1))
    assert p.reflectivity.tolist() == list(range(96)) and set(p.tag.tolist()) == {2}
    # point i's time = timestamp + i * time_interval * 100 / dot_num
    assert p.t_ns[0] == 5_000_000 and p.t_ns[48] == 5_000_000 + 48 * 4800 * 100 // 96


def test_nan_points_are_sent_as_no_return():
    p = livox.parse_packet(livox.build_point_packet(np.array([[np.nan, 1, 1], [1, 2, 3]]), timestamp=0,
                                                    time_interval=1, udp_cnt=0))
    assert p.xyz[0].tolist() == [0, 0, 0] and p.xyz[1].tolist() == [1, 2, 3]


def test_imu_packet_round_trip():
    pkt = livox.build_imu_packet([0.1, -0.2, 0.3], [0.0, 0.01, -1.0], timestamp=42, udp_cnt=9)
    assert len(pkt) == 36 + 24
    p = livox.parse_packet(pkt)
    assert isinstance(p, livox.ImuPacket) and p.t_ns == 42 and p.header.data_type == livox.TYPE_IMU
    np.testing.assert_allclose(p.gyro, [0.1, -0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(p.acc, [0.0, 0.01, -1.0], rtol=1e-6)


def test_packets_of_a_scan_and_batch_decode():
    xyz = np.random.default_rng(1).uniform(-5, 5, (250, 3))
    t = np.arange(250, dtype=np.int64) * 5000 + 10**9
    pkts = livox.build_point_packets(xyz, t, points_per_packet=96, udp_cnt=65534)
    assert [livox.parse_header(p).dot_num for p in pkts] == [96, 96, 58]
    assert [livox.parse_header(p).udp_cnt for p in pkts] == [65534, 65535, 0]
    b = livox.decode_batch(pkts + [b"junk"])
    assert len(b.headers) == 3 and [e.reason for e in b.errors] == ["truncated"]
    np.testing.assert_allclose(b.xyz, xyz, atol=1e-3)
    assert np.all(np.abs(b.t_ns - t) <= 1)


def _reason(buf) -> str:
    with pytest.raises(livox.LivoxDecodeError) as e:
        livox.parse_packet(buf)
    return e.value.reason


def test_bad_packets_raise_with_a_reason():
    good = livox.build_point_packet(np.ones((4, 3)), timestamp=1, time_interval=1, udp_cnt=0)
    assert _reason(good[:20]) == "truncated"
    assert _reason(good[:-1]) == "length_mismatch"  # header length no longer matches
    garbled = bytearray(good)
    garbled[40] ^= 0xFF
    assert _reason(bytes(garbled)) == "crc"
    unknown = bytearray(good)
    unknown[10] = 9
    struct.pack_into("<I", unknown, 24, zlib.crc32(bytes(unknown[28:])))
    assert _reason(bytes(unknown)) == "unknown_data_type"
    wrong_dots = bytearray(good)
    struct.pack_into("<H", wrong_dots, 5, 5)
    struct.pack_into("<I", wrong_dots, 24, 0)  # crc not filled in: not checked
    assert _reason(bytes(wrong_dots)) == "dot_num_mismatch"
    nan_imu = bytearray(livox.build_imu_packet([0, 0, 0], [0, 0, 1], timestamp=0, udp_cnt=0))
    struct.pack_into("<f", nan_imu, 36, float("nan"))
    struct.pack_into("<I", nan_imu, 24, zlib.crc32(bytes(nan_imu[28:])))
    assert _reason(bytes(nan_imu)) == "nan_imu"


def test_crc16_ccitt_false_check_value():
    assert livox.crc16_ccitt_false(b"123456789") == 0x29B1


def test_control_frame_exact_bytes_and_round_trip():
    f = livox.ControlFrame(livox.CMD_DISCOVERY, livox.CMD_TYPE_CMD, seq=1)
    raw = f.encode()
    assert len(raw) == 24 and raw[0] == 0xAA and raw[1] == 0
    assert struct.unpack_from("<HIHBB", raw, 2) == (24, 1, 0, 0, 0)
    assert struct.unpack_from("<H", raw, 18)[0] == livox.crc16_ccitt_false(raw[:18])
    assert struct.unpack_from("<I", raw, 20)[0] == 0  # no data
    ack_data = livox.discovery_ack_data("47MDL9E0000042", "192.168.1.142", 56100)
    ack = livox.parse_control(livox.ControlFrame(livox.CMD_DISCOVERY, livox.CMD_TYPE_ACK, 1, ack_data,
                                                 livox.SENDER_LIDAR).encode())
    assert struct.unpack_from("<I", ack.encode(), 20)[0] == zlib.crc32(ack_data)
    d = livox.parse_discovery_ack(ack.data)
    assert (d.ret_code, d.dev_type, d.sn, d.ip, d.cmd_port) == (0, 9, "47MDL9E0000042", "192.168.1.142", 56100)


def test_configuration_key_values():
    items = [(livox.KEY_HOST_POINT, livox.host_address_value("127.0.0.1", 56301, 56300)),
             (livox.KEY_WORK_MODE, bytes([livox.WORK_MODE_NORMAL]))]
    data = livox.encode_key_values(items)
    assert data[:4] == struct.pack("<HH", 2, 0)
    assert data[4:8] == struct.pack("<HH", 0x0006, 8) and data[8:12] == bytes([127, 0, 0, 1])
    assert livox.parse_key_values(data) == items
    assert livox.parse_host_address(items[0][1]) == ("127.0.0.1", 56301, 56300)
    with pytest.raises(livox.LivoxDecodeError):
        livox.parse_key_values(data[:-1])
    assert livox.parse_config_ack(livox.config_ack_data(1, 0x001A)) == (1, 0x001A)


def test_bad_control_frames():
    raw = bytearray(livox.ControlFrame(livox.CMD_CONFIG, livox.CMD_TYPE_CMD, 5, b"\x00\x00\x00\x00").encode())
    for mutate, reason in ((lambda b: b.__setitem__(0, 0x55), "bad_sof"), (lambda b: b.__setitem__(8, 9), "crc"),
                           (lambda b: b.__setitem__(24, 1), "crc")):
        bad = bytearray(raw)
        mutate(bad)
        with pytest.raises(livox.LivoxDecodeError) as e:
            livox.parse_control(bytes(bad))
        assert e.value.reason == reason
    with pytest.raises(livox.LivoxDecodeError):
        livox.parse_control(bytes(raw[:10]))

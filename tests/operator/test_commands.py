"""Payload validation: what an operator may send, and how everything else is refused."""
import json

import pytest
from hypothesis import given, strategies as st

from pimd.operator_commands import (EStop, Heartbeat, ModeRequest, Record, Rejected, Reset, Velocity, VelocityLimits,
                                    encode_command, parse_command)

LIM = VelocityLimits(vx=(-0.5, 1.0), vy=(-0.3, 0.3), wz=(-1.0, 1.0))


def _reason(topic, payload):
    with pytest.raises(Rejected) as e:
        parse_command(topic, payload, LIM)
    return e.value.reason


def test_velocity_is_clamped_to_the_limits():
    assert parse_command("vel", b'{"vx": 0.4, "vy": -0.1, "wz": 0.2}', LIM) == Velocity(0.4, -0.1, 0.2)
    v = parse_command("vel", b'{"vx": 5, "vy": -2.0, "wz": 9}', LIM)
    assert (v.vx, v.vy, v.wz, v.clamped) == (1.0, -0.3, 1.0, True)


@pytest.mark.parametrize("topic,payload,reason", [
    ("vel", b'{"vx": 0.1, "vy": 0, "wz": 0, "turbo": true}', "unknown_field"),
    ("vel", b'{"vx": 0.1, "vy": 0}', "missing_field"),
    ("vel", b'{"vx": NaN, "vy": 0, "wz": 0}', "not_json"),
    ("vel", b'{"vx": Infinity, "vy": 0, "wz": 0}', "not_json"),
    ("vel", b'{"vx": 1e999, "vy": 0, "wz": 0}', "bad_value"),
    ("vel", ('{"vx": 1%s, "vy": 0, "wz": 0}' % ("0" * 400)).encode(), "bad_value"),
    ("vel", b'{"vx": true, "vy": 0, "wz": 0}', "bad_value"),
    ("vel", b'{"vx": "1", "vy": 0, "wz": 0}', "bad_value"),
    ("vel", b"[0.1, 0, 0]", "not_object"),
    ("vel", b"\xff\xfe", "not_json"),
    ("vel", b'{"vx": 0.1' + b" " * 2000 + b"}", "oversize"),
    ("mode", b'{"mode": "fly"}', "bad_value"),
    ("mode", b'{"mode": "reset"}', "bad_value"),
    ("record", b"{}", "missing_field"),
    ("reset", b'{"force": true}', "unknown_field"),
    ("launch", b"{}", "unknown_topic"),
])
def test_bad_payloads_are_refused_with_a_reason(topic, payload, reason):
    assert _reason(topic, payload) == reason


@pytest.mark.parametrize("payload,reason", [
    (json.dumps({"reason": "r" * 270}).encode(), "r" * 200 + "..."),
    (b"not json", "(payload not read: not_json)"),
    (b'{"reason": 7}', "(payload not read: bad_value)"),
    (b'{"why": "x"}', "(payload not read: unknown_field)"),
    (b"[1]", "(payload not read: not_object)"),
    (b" " * 5000, "(payload not read: oversize)"),
])
def test_an_estop_is_never_refused(payload, reason):
    """An operator who pressed the button with a long note (or a console that mangled it) still stops the robot."""
    assert parse_command("estop", payload, LIM) == EStop(reason)


def test_empty_payloads_mean_no_fields():
    assert parse_command("estop", b"", LIM) == EStop()
    assert parse_command("reset", b"", LIM) == Reset()
    assert parse_command("heartbeat", b"", LIM) == Heartbeat()


@pytest.mark.parametrize("cmd", [ModeRequest("walk"), EStop("button"), EStop(), Reset(), Record(True), Record(False),
                                 Heartbeat(7), Heartbeat(8, end=True), Velocity(0.25, -0.125, 0.5)])
def test_what_the_console_encodes_the_daemon_parses(cmd):
    assert parse_command(*encode_command(cmd), LIM) == cmd


@given(st.dictionaries(st.text(max_size=8), st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=5),
                                                      st.booleans(), st.none()), max_size=5),
       st.sampled_from(["vel", "mode", "estop", "reset", "heartbeat", "record", "x"]))
def test_any_json_object_is_parsed_or_refused_never_crashes(data, topic):
    try:
        payload = json.dumps(data).encode()
        cmd = parse_command(topic, payload, LIM)
    except Rejected:
        return
    if isinstance(cmd, Velocity):
        assert LIM.vx[0] <= cmd.vx <= LIM.vx[1] and LIM.vy[0] <= cmd.vy <= LIM.vy[1] and LIM.wz[0] <= cmd.wz <= LIM.wz[1]

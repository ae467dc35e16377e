"""The GR-1 transport settings: the robot config's, an endpoints file merged on top, and the
one-line refusals of bad ones."""
from __future__ import annotations

import dataclasses

import pytest

from pimd.drivers.gr1.config import load_can_config, load_fsa_config, merge, transport_settings
from pimd.errors import ConfigError


def with_transports(robot, **over):
    return dataclasses.replace(robot, transports=merge(robot.transports, over))


def test_the_robot_configs_own_settings(gr1):
    fsa = load_fsa_config(gr1)
    assert fsa.firmware == "v1" and fsa.imu.kind == "hipnuc" and len(fsa.actuators) == 32
    assert fsa.actuators["l_hip_roll"].ip == "192.168.137.70" and fsa.actuators["r_wrist_roll"].ip == "192.168.137.36"
    assert {a.port for a in fsa.actuators.values()} == {2335}
    can = load_can_config(gr1)
    assert can.buses["can0"].bus_kwargs() == {"interface": "socketcan", "channel": "can0", "bitrate": 1_000_000}
    assert len({(m.bus, m.id) for m in can.motors.values()}) == 32 and can.poll
    for joint, m in can.motors.items():  # every stand and policy gain fits its motor's ranges
        ranges = can.models[m.model]
        assert ranges.kp[0] <= gr1.stand.kp[joint] <= ranges.kp[1] and ranges.kd[0] <= gr1.stand.kd[joint] <= ranges.kd[1]
        if joint in gr1.policy.kp:
            assert gr1.policy.kp[joint] <= ranges.kp[1] and gr1.policy.kd[joint] <= ranges.kd[1]
        assert ranges.torque[1] >= gr1.limits[joint].effort or "ankle" in joint


def test_an_endpoints_file_replaces_addresses_only(gr1):
    eps = {"robot": "gr1", "transport": "fsa-udp", "imu": {"kind": "udp", "ip": "127.0.0.1", "port": 4000},
           "actuators": {j: {"ip": "127.0.0.1", "port": 5000 + k} for k, j in enumerate(gr1.joint_names)}}
    fsa = load_fsa_config(gr1, eps)
    assert fsa.actuators["l_knee_pitch"].port == 5003 and fsa.actuators["l_knee_pitch"].torque_constant == 2.5
    assert fsa.imu.kind == "udp" and fsa.imu.device == "/dev/ttyUSB0"
    can = load_can_config(gr1, {"buses": {"can0": {"interface": "slcan", "channel": "/dev/pts/7", "options": {"timeout": 0.0}}}})
    assert can.buses["can0"].bus_kwargs() == {"interface": "slcan", "channel": "/dev/pts/7", "timeout": 0.0, "bitrate": 1_000_000}


@pytest.mark.parametrize("over,message", [
    ({"fsa-udp": {"firmware": "v3"}}, r"field 'transports.fsa-udp.firmware': value 'v3' is not one of \['v1', 'v2'\]"),
    ({"fsa-udp": {"actuators": {"l_knee_pitch": {"ip": "192.168.137.72"}}}}, r"actuators.l_knee_pitch': 192.168.137.72:2335 is also l_hip_pitch's"),
    ({"fsa-udp": {"actuators": {"l_knee_pitch": {"ip": "127.0.0.1"}}}}, r"mixes loopback \(l_knee_pitch: 127.0.0.1\) and robot"),
    ({"fsa-udp": {"actuators": {"l_knee_pitch": {"ip": "10.0.0.300"}}}}, r"actuators.l_knee_pitch.ip': '10.0.0.300' is not an IPv4"),
    ({"fsa-udp": {"actuators": {"l_knee_pitch": {"direction": 2}}}}, r"actuators.l_knee_pitch.direction': must be 1 or -1"),
    ({"fsa-udp": {"actuators": {"l_knee_pitch": {"torque_constant": 0.0}}}}, r"torque_constant': must be a finite number > 0"),
    ({"fsa-udp": {"actuators": {"tail": {"ip": "192.168.137.99", "torque_constant": 1.0}}}}, r"actuators.tail': not a hardware joint"),
    ({"fsa-udp": {"loss_limit": 0}}, r"loss_limit': must be at least 1"),
    ({"fsa-udp": {"imu": {"kind": "udp", "port": 0}}}, r"imu.port': must be 1..65535"),
    ({"fsa-udp": {"imu": {"baudrate": 0}}}, r"field 'transports.fsa-udp.imu.baudrate': must be positive, got 0"),
    ({"can": {"imu": {"device": ""}}}, r"field 'transports.can.imu.device': the HiPNUC serial port is required"),
    ({"fsa-udp": {"reply_timout_s": 0.01}}, r"reply_timout_s': unknown key"),
    ({"can": {"motors": {"l_knee_pitch": {"bus": "can9"}}}}, r"motors.l_knee_pitch.bus': unknown bus 'can9'"),
    ({"can": {"motors": {"l_knee_pitch": {"id": 3}}}}, r"motors.l_knee_pitch.id': id 3 on can0 is also l_hip_pitch's"),
    ({"can": {"motors": {"l_knee_pitch": {"model": "huge"}}}}, r"unknown model 'huge'"),
    ({"can": {"models": {"large": {"kp": [10.0, 5.0]}}}}, r"models.large.kp': must be \(min, max\) with min < max"),
])
def test_bad_settings_are_refused_in_one_line(gr1, over, message):
    robot = with_transports(gr1, **over)
    load = load_fsa_config if "fsa-udp" in over else load_can_config
    with pytest.raises(ConfigError, match=message) as err:
        load(robot)
    assert "\n" not in str(err.value) and "gr1.yaml" in str(err.value)


def test_a_missing_actuator_is_named(gr1):
    robot = dataclasses.replace(gr1, transports={**gr1.transports, "fsa-udp": {
        **gr1.transports["fsa-udp"], "actuators": {k: v for k, v in gr1.transports["fsa-udp"]["actuators"].items()
                                                   if k != "head_roll"}}})
    with pytest.raises(ConfigError, match=r"field 'transports.fsa-udp.actuators.head_roll': missing"):
        load_fsa_config(robot)
    with pytest.raises(ConfigError, match=r"field 'transports.ethercat': missing"):
        transport_settings(gr1, "ethercat", None)

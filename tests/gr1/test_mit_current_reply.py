"""MIT-mode motors whose reply carries current: the command's feed-forward field is still torque
(facts: can-mit-actuators.md, "feed-forward torque 12 bits", tau = kp (p_des - p) + kd (v_des - v)
+ t_ff); only the reply's field is current, read as torque through the torque constant. Values
below are worked out by hand from the facts' linear mapping, not from the encoder."""
from __future__ import annotations

import can
import numpy as np
import pytest

from pimd.drivers.gr1.can_transport import CanTransport
from pimd.drivers.gr1.config import load_can_config
from pimd.drivers.gr1.faults import FaultLog
from pimd.errors import ConfigError
from pimd.robot_config import load_robot_config

KT = 2.0  # N*m per A
CURRENT = (-30.0, 30.0)  # A
JOINT = "l_shoulder_pitch"  # a "medium" motor: torque range +-60 N*m in gr1.yaml


@pytest.fixture(scope="module")
def transport():
    robot = load_robot_config("gr1")
    cfg = load_can_config(robot, {"models": {"medium": {"reply_field": "current", "torque_constant": KT,
                                                         "current": list(CURRENT)}}})
    assert cfg.models["medium"].torque == (-60.0, 60.0)
    return CanTransport(robot.joint_names, cfg, FaultLog())


def test_command_feed_forward_is_torque_not_current(transport):
    n, i = transport.n, transport.joints.index(JOINT)
    tau = np.zeros(n)
    tau[i] = 3.0
    frames, _ = transport.command_frames(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), tau)
    f = frames[i]
    t_code = ((f[6] & 0xF) << 8) | f[7]
    # 3 N*m over [-60, 60] on 12 bits: (3 + 60) / 120 * 4095 = 2149.9 (1.5 "A" would be 2098.1)
    assert abs(t_code - 63.0 / 120.0 * 4095) <= 0.5


def test_reply_current_field_reads_as_torque(transport):
    i = transport.joints.index(JOINT)
    # By hand: p mid-scale (0 rad), v mid-scale, current 2.5 A over [-30, 30]: (32.5 / 60) * 4095 = 2218.1 -> 2218
    c = 2218
    data = bytes((transport._ids[i], 0x80, 0x00, 0x80, 0x00 | (c >> 8), c & 0xFF))
    transport._waiting[i] = True
    transport._handle(transport._bus_of[i], can.Message(arbitration_id=0, data=data, is_extended_id=False), stale=False)
    current = CURRENT[0] + c * (CURRENT[1] - CURRENT[0]) / 4095
    assert transport.tau[i] == pytest.approx(KT * current, abs=1e-9)
    assert transport.tau[i] == pytest.approx(5.0, abs=KT * 60 / 4095)


def test_current_reply_needs_its_range():
    robot = load_robot_config("gr1")
    with pytest.raises(ConfigError, match=r"models.medium.current': required with reply_field current"):
        load_can_config(robot, {"models": {"medium": {"reply_field": "current", "torque_constant": KT}}})

"""Every velocity source inside one envelope: the operator bus clamps what it receives, the loop
clamps the rest (the robot's own remote, flags, scripts) to the same limits."""
import logging

import numpy as np

from fault_harness import Harness
from pimd.modes import Mode


def test_a_remote_velocity_beyond_the_limits_is_clamped(robot, standing, stand_policy, caplog):
    """H1's remote maps full stick to 1 m/s backward and 0.5 m/s sideways (its RemoteMapping), past
    the bus limits and the trainer's command ranges (-0.5 m/s, 0.4 m/s): the policy was handed a
    command it never saw in training."""
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=8, velocity=(0.2, 0.0, 0.0))
    h.at(5, lambda h: h.driver.operator.append(("velocity", (-1.0, 0.5, -0.4))))
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(9)
    np.testing.assert_allclose(h.records[4].velocity_seen, [0.2, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(h.records[-1].velocity_seen, [-0.5, 0.3, -0.4], atol=1e-6)  # the default limits
    assert "velocity command (-1, 0.5, -0.4) clamped to the limits vx [-0.5, 1], vy [-0.3, 0.3], wz [-1, 1]" in caplog.text
    assert h.loop.safety.trips == []


def test_a_nan_velocity_still_trips(robot, standing, stand_policy):
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=9)
    h.at(3, lambda h: h.loop.set_velocity(float("nan"), 0.0, 0.0))
    h.run(5)
    assert h.loop.safety.latched.monitor == "nan_observation" and h.loop.modes.mode == Mode.DAMP

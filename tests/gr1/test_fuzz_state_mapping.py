"""What the GR-1 transports can hand the driver (any reading within their plausibility bounds, or the
CAN ranges) mapped to joint space through the closed-chain ankles: never a non-finite RobotState
value, ankles always reported inside the joint-limit box, whatever the motor angles."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pimd.drivers.gr1.ankle import AnkleGeometry
from pimd.drivers.gr1.fsa_transport import PLAUSIBLE
from pimd.drivers.gr1.motor_space import MotorSpace
from pimd.robot_config import load_robot_config

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
Q_MAX = PLAUSIBLE["position_deg"] * math.pi / 180  # what an FSA reply may still read as
DQ_MAX = PLAUSIBLE["velocity_dps"] * math.pi / 180
TAU_MAX = PLAUSIBLE["torque_nm"]


@pytest.fixture(scope="module", params=["T1", "T2", "T3"])
def space(request):
    return MotorSpace(load_robot_config("gr1").joint_names, AnkleGeometry.for_variant(request.param))


def scaled(limit: float):
    return st.one_of(st.floats(-limit, limit), st.floats(-1.0, 1.0), st.sampled_from([0.0, limit, -limit]))


@FUZZ
@given(st.lists(st.tuples(scaled(Q_MAX), scaled(DQ_MAX), scaled(TAU_MAX)), min_size=4, max_size=4), st.integers(0, 3))
def test_any_plausible_ankle_motor_reading_maps_to_a_finite_state_inside_the_limits(space, motors, repeat):
    n = space.n
    q, dq, tau = np.zeros(n), np.zeros(n), np.zeros(n)
    slots = space.slots.ravel()
    for k in range(repeat + 1):  # the forward solve is warm-started: a sequence, not one call
        q[slots], dq[slots], tau[slots] = np.array(motors).T * (1.0 if k == repeat else 0.5 ** (repeat - k))
        m = space.state_from_motors(q, dq, tau)
        for name in ("q", "dq", "tau", "excess"):
            assert np.isfinite(getattr(m, name)).all(), name
    g = space.pair.geometry
    pitch, roll = m.q[space.slots[:, 0]], m.q[space.slots[:, 1]]
    assert (pitch >= g.pitch_limits[0] - 1e-9).all() and (pitch <= g.pitch_limits[1] + 1e-9).all()
    assert (roll >= g.roll_limits[0] - 1e-9).all() and (roll <= g.roll_limits[1] + 1e-9).all()

"""GR-1 parallel ankle: Pinocchio closed chain vs an independent closed form of the facts'
geometry, Jacobians vs finite differences, torques by virtual work, clamping."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.gr1.ankle import (AnkleGeometry, AnklePair, ParallelAnkle, ankle_rates, ankle_torque, motor_rates,
                                    motor_torque)
from pimd.errors import ConfigError
from pimd.typed_config import from_dict, to_dict

PITCH = (-1.05, 0.52)
ROLL = (-0.44, 0.44)
GRID = [(p, r) for p in np.linspace(*PITCH, 15) for r in np.linspace(*ROLL, 11)]
# For the costlier checks, and differences that must not cross the limits (clamped there).
SPARSE = [(p, r) for p in np.linspace(PITCH[0] + 1e-3, PITCH[1] - 1e-3, 7)
          for r in np.linspace(ROLL[0] + 1e-3, ROLL[1] - 1e-3, 5)]

# The facts' table again, in its own units (mm, degrees), left leg: independent of the module.
FACTS_MM = {
    "T1": {"ra": ((0, 13.5, 260), (0, -13.5, 205)), "rc": ((-48.6, 13.5, 11.75), (-48.6, -13.5, 11.75)),
           "crank": 50, "rods": (260, 205), "offset": 13.592},
    "T2": {"ra": ((0, 25, 260), (0, -25, 205)), "rc": ((-53.95, 25, 10.68), (-53.95, -25, 10.68)),
           "crank": 55, "rods": (260, 205), "offset": 11.2},
}


def rot(pitch: float, roll: float) -> np.ndarray:
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return ry @ rx


def closed_form(variant: str, side: str, pitch: float, roll: float) -> tuple[float, float] | None:
    """Per rod |R rc - rb(theta)| = L with rb(theta) = ra + c (-cos(off + theta), 0,
    sin(off + theta)). With d = R rc - ra this is -dx cos(off+theta) + dz sin(off+theta) = k,
    k = (|d|^2 + c^2 - L^2) / 2c, i.e. A cos(theta) + B sin(theta) = k. None if unreachable."""
    t = FACTS_MM[variant]
    off, c = math.radians(t["offset"]), t["crank"]
    mirror = np.array([1, 1 if side == "left" else -1, 1])
    out = []
    for ra, rc, length in zip(t["ra"], t["rc"], t["rods"]):
        d = rot(pitch, roll) @ (mirror * np.array(rc, float)) - mirror * np.array(ra, float)
        k = (d @ d + c * c - length * length) / (2 * c)
        a = -d[0] * math.cos(off) + d[2] * math.sin(off)
        b = d[0] * math.sin(off) + d[2] * math.cos(off)
        h = math.hypot(a, b)
        if abs(k) > h:
            return None
        roots = [math.remainder(math.atan2(b, a) + s * math.acos(k / h), 2 * math.pi) for s in (1, -1)]
        out.append(min(roots, key=abs))  # the assembly branch through the zero pose
    return out[0], out[1]


@pytest.fixture(scope="module", params=[(v, s) for v in ("T1", "T2") for s in ("left", "right")],
                ids=lambda p: f"{p[0]}-{p[1]}")
def ankle(request) -> ParallelAnkle:
    variant, side = request.param
    return ParallelAnkle(AnkleGeometry.for_variant(variant), side)


def test_inverse_matches_the_independent_closed_form_over_the_joint_range(ankle):
    for pitch, roll in GRID:
        expected = closed_form(ankle.geometry.variant, ankle.side, pitch, roll)
        assert expected is not None, "the mechanism reaches the whole joint range"
        got = ankle.inverse(pitch, roll)
        assert not got.clamped
        assert got.upper == pytest.approx(expected[0], abs=1e-6)
        assert got.lower == pytest.approx(expected[1], abs=1e-6)


def test_forward_inverts_inverse_along_a_sweep_and_after_jumps(ankle):
    order = list(GRID) + list(np.random.default_rng(0).permutation(GRID))  # smooth, then jumping around
    for pitch, roll in order:
        motors = ankle.inverse(pitch, roll)
        pose = ankle.forward(motors.upper, motors.lower)
        assert not pose.clamped
        assert abs(pose.pitch - pitch) < 1e-6 and abs(pose.roll - roll) < 1e-6
        assert (pose.upper, pose.lower) == (motors.upper, motors.lower)


_T2_RIGHT = ParallelAnkle(AnkleGeometry.for_variant("T2"), "right")


@settings(max_examples=200, deadline=None)
@given(st.floats(*PITCH), st.floats(*ROLL))
def test_forward_inverse_round_trip_anywhere_in_range(pitch, roll):
    m = _T2_RIGHT.inverse(pitch, roll)
    pose = _T2_RIGHT.forward(m.upper, m.lower)
    assert not pose.clamped and abs(pose.pitch - pitch) < 1e-6 and abs(pose.roll - roll) < 1e-6


def test_the_pinocchio_model_closes_the_loop(ankle):
    """The model's crank tips and foot rod ends are one rod length apart at every solution."""
    model = ankle.model
    data = model.createData()
    lengths = (ankle.geometry.rod_length_upper, ankle.geometry.rod_length_lower)
    for pitch, roll in GRID[::7]:
        m = ankle.inverse(pitch, roll)
        q = pin.neutral(model)
        for name, value in (("ankle_pitch", pitch), ("ankle_roll", roll), ("crank_upper", m.upper),
                            ("crank_lower", m.lower)):
            q[model.joints[model.getJointId(f"{ankle.side}_{name}")].idx_q] = value
        pin.framesForwardKinematics(model, data, q)
        for rod, length in zip(("upper", "lower"), lengths):
            tip = data.oMf[model.getFrameId(f"{ankle.side}_crank_{rod}_tip")].translation
            end = data.oMf[model.getFrameId(f"{ankle.side}_foot_{rod}_rod_end")].translation
            assert np.linalg.norm(tip - end) == pytest.approx(length, abs=1e-9)


def test_jacobian_matches_central_differences_both_ways(ankle):
    h = 1e-6
    for pitch, roll in SPARSE:
        jac = ankle.jacobian(pitch, roll)
        fd = np.empty((2, 2))
        for j, (dp, dr) in enumerate(((h, 0.0), (0.0, h))):
            plus, minus = ankle.inverse(pitch + dp, roll + dr), ankle.inverse(pitch - dp, roll - dr)
            fd[:, j] = [(plus.upper - minus.upper) / (2 * h), (plus.lower - minus.lower) / (2 * h)]
        np.testing.assert_allclose(jac, fd, atol=1e-5)
        # ... and the inverse map against differences of forward (ankle rates from motor rates).
        m = ankle.inverse(pitch, roll)
        hm = 1e-5
        fd_inv = np.empty((2, 2))
        for j, (du, dl) in enumerate(((hm, 0.0), (0.0, hm))):
            plus, minus = ankle.forward(m.upper + du, m.lower + dl), ankle.forward(m.upper - du, m.lower - dl)
            fd_inv[:, j] = [(plus.pitch - minus.pitch) / (2 * hm), (plus.roll - minus.roll) / (2 * hm)]
        np.testing.assert_allclose(np.column_stack([ankle_rates(jac, e) for e in np.eye(2)]), fd_inv, atol=1e-5)
        # forward and inverse hand back the J of their pose (forward's from its last Newton
        # iterate, within the solve's step tolerance of the pose)
        np.testing.assert_allclose(ankle.forward(m.upper, m.lower).jacobian, jac, atol=1e-4)
        np.testing.assert_allclose(m.jacobian, jac, atol=1e-12)


def test_torques_map_by_virtual_work(ankle):
    rng = np.random.default_rng(1)
    for pitch, roll in SPARSE:
        jac = ankle.jacobian(pitch, roll)
        tau_motor = rng.normal(size=2) * 20
        tau_ankle = ankle_torque(jac, tau_motor)
        dq = rng.normal(size=2) * 1e-6  # a small real displacement of the mechanism
        before, after = ankle.inverse(pitch, roll), ankle.inverse(pitch + dq[0], roll + dq[1])
        dtheta = np.array([after.upper - before.upper, after.lower - before.lower])
        assert tau_motor @ dtheta == pytest.approx(tau_ankle @ dq, rel=1e-4, abs=1e-12)
        np.testing.assert_allclose(motor_torque(jac, tau_ankle), tau_motor, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ankle_rates(jac, motor_rates(jac, dq)), dq, rtol=1e-12, atol=1e-20)


def test_zero_pose_is_motor_zero_and_pitch_moves_both_motors_alike(ankle):
    zero = ankle.inverse(0.0, 0.0)
    assert abs(zero.upper) < 1e-4 and abs(zero.lower) < 1e-4  # the tables are rounded to 0.01 mm
    m = ankle.inverse(-0.3, 0.0)
    assert m.upper == pytest.approx(-0.3, abs=0.03) and m.lower == pytest.approx(-0.3, abs=0.03)


def test_roll_sanity_figure_of_the_facts_on_t2():
    """+10 deg roll gives roughly +4.5 / -4.8 deg on T2 (left leg; the right leg is its mirror)."""
    geometry = AnkleGeometry.for_variant("T2")
    left, right = ParallelAnkle(geometry, "left"), ParallelAnkle(geometry, "right")
    m = left.inverse(0.0, math.radians(10))
    assert math.degrees(m.upper) == pytest.approx(4.5, abs=0.3)
    assert math.degrees(m.lower) == pytest.approx(-4.8, abs=0.3)
    for pitch, roll in GRID[::5]:
        a, b = left.inverse(pitch, roll), right.inverse(pitch, -roll)
        assert (a.upper, a.lower) == pytest.approx((b.upper, b.lower), abs=1e-12)


def test_inverse_clamps_targets_out_of_the_workspace(ankle):
    variant, side = ankle.geometry.variant, ankle.side
    # a pose where a rod cannot reach its crank at all
    nowhere = next((p, r) for p in np.linspace(-3, 3, 31) for r in np.linspace(-3, 3, 31)
                   if closed_form(variant, side, p, r) is None)
    for target, expected in ((nowhere, tuple(np.clip(nowhere, (PITCH[0], ROLL[0]), (PITCH[1], ROLL[1])))),
                             ((-3.0, 0.0), (PITCH[0], 0.0)), ((1.0, 0.2), (PITCH[1], 0.2)),
                             ((0.1, -0.9), (0.1, ROLL[0])), ((2.0, 2.0), (PITCH[1], ROLL[1]))):
        m = ankle.inverse(*target)
        assert m.clamped
        assert (m.pitch, m.roll) == pytest.approx(expected)
        assert (m.upper, m.lower) == pytest.approx(closed_form(variant, side, *expected), abs=1e-6)
    nan = ankle.inverse(float("nan"), 0.1)
    assert nan.clamped and np.isfinite([nan.pitch, nan.roll, nan.upper, nan.lower]).all()
    assert not ankle.inverse(*PITCH[:1], ROLL[1]).clamped  # the boundary itself is reachable


def test_forward_clamps_unreachable_motor_angles_to_the_nearest_pose(ankle):
    reachable = np.array([[ankle.inverse(p, r).upper, ankle.inverse(p, r).lower] for p, r in GRID])
    for target in ((0.6, -0.6), (1.0, 1.0), (-2.0, -1.9), (3.0, -3.0), (-0.5, 0.4)):
        pose = ankle.forward(*target)
        assert pose.clamped
        assert PITCH[0] <= pose.pitch <= PITCH[1] and ROLL[0] <= pose.roll <= ROLL[1]
        # the motor angles reported are those of the returned pose ...
        expected = closed_form(ankle.geometry.variant, ankle.side, pose.pitch, pose.roll)
        assert (pose.upper, pose.lower) == pytest.approx(expected, abs=1e-6)
        # ... and no pose of the workspace has motor angles nearer the target
        got = math.dist((pose.upper, pose.lower), target)
        assert got <= np.linalg.norm(reachable - target, axis=1).min() + 1e-6
    for bad in ((float("nan"), 0.1), (0.1, float("inf"))):
        pose = ankle.forward(*bad)
        assert pose.clamped and np.isfinite([pose.pitch, pose.roll, pose.upper, pose.lower]).all()
    # and the next ordinary reading solves as usual
    m = ankle.inverse(-0.2, 0.1)
    again = ankle.forward(m.upper, m.lower)
    assert not again.clamped and (again.pitch, again.roll) == pytest.approx((-0.2, 0.1), abs=1e-6)


def test_pair_matches_the_single_ankles():
    geometry = AnkleGeometry.for_variant("T1")
    pair = AnklePair(geometry)
    left, right = ParallelAnkle(geometry, "left"), ParallelAnkle(geometry, "right")
    for (pl, rl), (pr, rr) in zip(GRID[::3], reversed(GRID[::3])):
        inv = pair.inverse([[pl, rl], [pr, rr]])
        a, b = left.inverse(pl, rl), right.inverse(pr, rr)
        np.testing.assert_allclose(inv.motors, [[a.upper, a.lower], [b.upper, b.lower]], atol=1e-12)
        fwd = pair.forward(inv.motors)
        np.testing.assert_allclose(fwd.pose, [[pl, rl], [pr, rr]], atol=1e-6)
        assert not fwd.clamped.any() and not inv.clamped.any()
        np.testing.assert_allclose(pair.jacobian(fwd.pose), np.stack([a.jacobian, b.jacobian]), atol=1e-5)
        np.testing.assert_allclose(fwd.jacobian, pair.jacobian(fwd.pose), atol=1e-4)  # J at the last iterate
    # one unreachable side does not disturb the other
    good = left.inverse(0.1, 0.2)
    mixed = pair.forward([[good.upper, good.lower], [0.8, -0.8]])
    assert mixed.clamped.tolist() == [False, True]
    np.testing.assert_allclose(mixed.pose[0], [0.1, 0.2], atol=1e-6)
    assert pair.inverse([[0.0, 0.0], [5.0, 0.0]]).clamped.tolist() == [False, True]


def test_variants_and_geometry_config():
    with pytest.raises(ConfigError, match="unknown variant 'T9'.*T1, T2, T3"):
        AnkleGeometry.for_variant("T9")
    geometry = AnkleGeometry.for_variant("T1")
    assert geometry.crank_pivot_upper == pytest.approx((0.0, 0.0135, 0.26))
    with pytest.raises(ConfigError, match="side must be 'left' or 'right'"):
        ParallelAnkle(geometry, "middle")
    ParallelAnkle(AnkleGeometry.for_variant("T3"), "right")  # T3 reaches its range too
    # from a config file, with the same checks
    data = to_dict(geometry)
    assert from_dict(AnkleGeometry, data, "gr1.yaml") == geometry
    with pytest.raises(ConfigError, match="gr1.yaml: field 'ankle.rod_length_upper'.*zero pose"):
        from_dict(AnkleGeometry, {**data, "rod_length_upper": 0.27}, "gr1.yaml", "ankle")
    with pytest.raises(ConfigError, match="field 'crank_length'"):
        from_dict(AnkleGeometry, {**data, "crank_length": -0.05}, "gr1.yaml")
    # joint limits beyond the mechanism's reach are refused when the ankle is built
    with pytest.raises(ConfigError, match="T1: pose pitch=.* out of the mechanism's reach"):
        ParallelAnkle(dataclasses.replace(geometry, pitch_limits=(-2.6, 0.52)), "left")

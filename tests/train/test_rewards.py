"""Every reward term of the seed's table on constructed states with hand-computed values."""
import numpy as np
import pytest

from pimd.train import rewards as R

N_J = 4  # joints: 0 hip_roll, 1 knee, 2 waist, 3 shoulder


def params(**kw):
    p = dict(kp=np.array([100.0, 200.0, 50.0, 10.0]), q_default=np.array([0.0, 0.5, 0.0, 0.2]),
             pos_lower=np.full(N_J, -1.0), pos_upper=np.full(N_J, 1.0), vel_limit=np.full(N_J, 10.0),
             effort=np.full(N_J, 50.0), arm=np.array([3]), hip=np.array([0]), waist=np.array([2]),
             height_target=0.9, d_min=0.2, force_threshold=500.0)
    p.update(kw)
    return R.RewardParams(**p)


def state(**kw):
    """Standing still on flat ground: every penalty 0, both feet loaded, feet 0.3 m apart."""
    z = np.zeros((1, N_J))
    pts = np.zeros((1, 2, 5, 3))
    offs = np.array([[0.1, 0, 0], [0, 0, 0], [-0.1, 0, 0], [0, 0.03, 0], [0, -0.03, 0]])
    pts[0, 0] = offs + [0, 0.15, 0]
    pts[0, 1] = offs + [0, -0.15, 0]
    s = dict(cmd=np.zeros((1, 3)), lin_vel=np.zeros((1, 3)), ang_vel=np.zeros((1, 3)),
             gravity=np.array([[0.0, 0.0, -1.0]]), q=np.array([[0.0, 0.5, 0.0, 0.2]]), dq=z.copy(), dq_prev=z.copy(),
             q_target=np.array([[0.0, 0.5, 0.0, 0.2]]), tau=z.copy(), actions=z.copy(),
             last_actions=z.copy(), last_last_actions=z.copy(), base_height=np.array([0.9]), feet_points=pts,
             feet_ground=np.zeros((1, 2, 5)), feet_vel=np.zeros((1, 2, 3)),
             feet_force=np.array([[[0.0, 0.0, 250.0], [0.0, 0.0, 250.0]]]), contact=np.array([[True, True]]),
             first_contact=np.array([[False, False]]), yaw=np.zeros(1), dt=0.02)
    s.update(kw)
    return R.RewardState(**s)


def term(name, s, p=None):
    return float(R.TERMS[name](s, p or params())[0])


def test_table_has_every_row_with_the_seeds_weight():
    assert len(R.REWARD_WEIGHTS) == 28 and set(R.TERMS) == set(R.REWARD_WEIGHTS)
    assert R.REWARD_WEIGHTS["feet_stumble"] == -3.0 and R.REWARD_WEIGHTS["joint_acc"] == -2.5e-7
    assert R.REWARD_WEIGHTS["feet_lateral_distance"] == 2.5 and R.REWARD_WEIGHTS["no_fly"] == 0.25


def test_standing_still_has_no_penalty():
    s, p = state(), params()
    for name, w in R.REWARD_WEIGHTS.items():
        v = float(R.TERMS[name](s, p)[0])
        if name in ("tracking_lin_vel", "tracking_ang_vel"):
            assert v == pytest.approx(1.0)
        else:
            assert v == pytest.approx(0.0, abs=1e-12), name


def test_tracking():
    s = state(cmd=np.array([[1.0, 0.0, 0.5]]), lin_vel=np.array([[0.5, 0.5, 0.0]]), ang_vel=np.array([[0, 0, 0.0]]))
    assert term("tracking_lin_vel", s) == pytest.approx(np.exp(-0.5 / 0.25))
    assert term("tracking_ang_vel", s) == pytest.approx(np.exp(-0.25 / 0.25))


def test_base_motion_terms():
    s = state(lin_vel=np.array([[1.0, 2.0, 0.3]]), ang_vel=np.array([[0.2, -0.4, 1.0]]), gravity=np.array([[0.1, 0.2, -0.97]]))
    assert term("lin_vel_z", s) == pytest.approx(0.09)
    assert term("ang_vel_xy", s) == pytest.approx(0.2)
    assert term("orientation", s) == pytest.approx(0.05)


def test_joint_terms():
    dq = np.array([[1.0, -2.0, 0.0, 0.0]])
    s = state(dq=dq, dq_prev=np.zeros((1, N_J)), tau=np.array([[10.0, 20.0, 0.0, 0.0]]),
              lin_vel=np.array([[1.0, 0.0, 0.0]]), ang_vel=np.zeros((1, 3)))
    assert term("joint_acc", s) == pytest.approx((1 / 0.02) ** 2 + (2 / 0.02) ** 2)
    assert term("joint_power", s) == pytest.approx((10 + 40) / 1.0)
    assert term("joint_vel", s) == pytest.approx(5.0)
    assert term("torques", s) == pytest.approx((10 / 100) ** 2 + (20 / 200) ** 2)
    still = state(dq=dq, tau=np.array([[10.0, 20.0, 0.0, 0.0]]))
    assert term("joint_power", still) == pytest.approx(50 / 0.1)  # floored denominator


def test_tracking_error_and_deviations():
    q = np.array([[0.1, 0.7, -0.2, 0.5]])
    s = state(q=q)
    assert term("joint_tracking_error", s) == pytest.approx(0.01 + 0.04 + 0.04 + 0.09)
    assert term("hip_joint_deviation", s) == pytest.approx(0.01)
    assert term("waist_joint_deviation", s) == pytest.approx(0.04)
    assert term("arm_joint_deviation", s) == pytest.approx(0.09)


def test_limits():
    s = state(q=np.array([[1.2, 0.5, -1.5, 0.2]]), dq=np.array([[12.0, -11.0, 0.0, 0.0]]),
              tau=np.array([[50.0, -46.0, 10.0, 0.0]]))
    assert term("joint_pos_limits", s) == pytest.approx(0.2 + 0.5)
    assert term("joint_vel_limits", s) == pytest.approx(2.0 + 1.0)
    assert term("torque_limits", s) == pytest.approx(5.0 + 1.0)  # above 0.9 of the 50 N m effort


def test_body_height_rewards_the_target():
    assert term("body_height", state(base_height=np.array([0.8]))) == pytest.approx(-0.01)
    assert R.REWARD_WEIGHTS["body_height"] * term("body_height", state(base_height=np.array([0.8]))) < 0


def test_action_rate_and_smoothness():
    a, a1, a2 = np.array([[1.0, 0, 0, 0]]), np.array([[0.5, 0, 0, 0]]), np.array([[0.5, 1.0, 0, 0]])
    s = state(actions=a, last_actions=a1, last_last_actions=a2)
    assert term("action_rate", s) == pytest.approx(0.25)
    assert term("smoothness", s) == pytest.approx(0.5 ** 2 + 1.0)


def test_feet_clearance_weights_height_error_by_speed():
    pts = state().feet_points.copy()
    pts[0, 0, :, 2] += 0.03  # left foot 3 cm up, moving at 2 m/s
    s = state(feet_points=pts, feet_vel=np.array([[[2.0, 0.0, 0.5], [0.0, 0.0, 0.0]]]))
    assert term("feet_clearance", s) == pytest.approx((0.08 - 0.03) ** 2 * 2.0)


def test_stumble_contact_force_momentum():
    f = np.array([[[400.0, 0.0, 100.0], [0.0, 0.0, 700.0]]])
    s = state(feet_force=f, feet_vel=np.array([[[0.0, 0.0, -0.2], [0.0, 0.0, 0.1]]]))
    assert term("feet_stumble", s) == 1.0
    assert term("feet_contact_force", s) == pytest.approx(200.0)
    assert term("contact_momentum", s) == pytest.approx(0.2 * 100 + 0.1 * 700)
    assert term("feet_stumble", state(feet_force=np.array([[[200.0, 0.0, 100.0], [0.0, 0.0, 1.0]]]))) == 0.0


def test_no_fly_counts_single_support():
    assert term("no_fly", state(contact=np.array([[True, False]]))) == 1.0
    assert term("no_fly", state(contact=np.array([[False, False]]))) == 0.0


def test_feet_lateral_distance_in_the_base_frame():
    assert term("feet_lateral_distance", state()) == 0.0  # 0.3 m apart, d_min 0.2
    assert term("feet_lateral_distance", state(), params(d_min=0.5)) == pytest.approx(-0.2)
    # the same feet seen from a base turned 90 degrees: the lateral distance is now along x
    assert term("feet_lateral_distance", state(yaw=np.array([np.pi / 2]))) == pytest.approx(-0.2)


def test_feet_slip_skips_the_touchdown_step():
    v = np.array([[[0.3, 0.4, 0.0], [1.0, 0.0, 0.0]]])
    s = state(feet_vel=v, first_contact=np.array([[False, True]]))
    assert term("feet_slip", s) == pytest.approx(0.5)


def test_feet_ground_parallel_and_parallel():
    pts = state().feet_points.copy()
    pts[0, 0, 0, 2] = 0.05  # left toe lifted 5 cm: variance over the 5 points
    s = state(feet_points=pts)
    assert term("feet_ground_parallel", s) == pytest.approx(np.var([0.05, 0, 0, 0, 0]))
    toe_in = state().feet_points.copy()
    toe_in[0, 0, 0, 1] -= 0.05  # left toe turned inward: front distance 0.25, middle/hind 0.3
    assert term("feet_parallel", state(feet_points=toe_in)) == pytest.approx(np.var([0.25, 0.3, 0.3]))


def test_compute_sums_weighted_terms_times_dt():
    s = state(lin_vel=np.array([[0.0, 0.0, 1.0]]))
    total, parts = R.compute(s, params(), {"lin_vel_z": -0.5, "tracking_lin_vel": 1.0, "no_fly": 0.0})
    assert set(parts) == {"lin_vel_z", "tracking_lin_vel"}
    assert total[0] == pytest.approx((-0.5 * 1.0 + 1.0) * 0.02)

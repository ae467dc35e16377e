"""Observation layout, history order, and action -> target mapping."""
import dataclasses

import numpy as np
import pytest

from pimd.contract import PolicyContract
from pimd.observation import ActionMap, JointMap, Observer
from pimd.robot_config import load_robot_config
from pimd.tick_kernels import scan_state


@pytest.fixture(scope="module")
def h1():
    return load_robot_config("h1")


def test_projected_gravity():
    def gravity(quat):
        n = np.zeros(1)
        g = np.empty(3)
        assert scan_state(n, n, np.asarray(quat, dtype=float), np.zeros(3), n - 1, n + 1, n + 1, g)[0]
        return g

    assert np.allclose(gravity([1.0, 0, 0, 0]), [0, 0, -1])
    # pitched 90 degrees nose down about y: gravity points along +x of the base
    assert np.allclose(gravity([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0]), [1, 0, 0], atol=1e-12)


def test_one_step_layout_hand_computed(h1):
    c = PolicyContract.for_robot(h1)
    n = 19
    obs = Observer(c)
    q = np.array(c.default_joint_pos) + 0.1
    dq = np.arange(n, dtype=float)
    step = obs.one_step_obs(np.array([1.0, -0.5, 2.0]), np.array([0.4, 0.0, -4.0]), np.array([0, 0, -1.0]), q, dq)
    assert step.shape == (66,)
    # commands * [2, 2, 0.25], ang vel * 0.25, gravity, (q - default) * 1, dq * 0.05, last action
    expected = np.concatenate([[2.0, -1.0, 0.5], [0.1, 0.0, -1.0], [0, 0, -1.0], np.full(n, 0.1), dq * 0.05, np.zeros(n)])
    assert np.allclose(step, expected, atol=1e-6)
    assert c.observation_names()[9] == "joint_pos/left_hip_yaw_joint"


def test_observation_clip(h1):
    c = dataclasses.replace(PolicyContract.for_robot(h1), obs_clip=5.0)
    step = Observer(c).one_step_obs(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(19), np.full(19, 1e6))
    assert step.max() == 5.0


@pytest.mark.parametrize("order", ["newest_first", "newest_last"])
def test_history_order(h1, order):
    c = dataclasses.replace(PolicyContract.for_robot(h1), history_order=order, history_length=3)
    obs = Observer(c)
    z = np.zeros(19)
    for k in (1.0, 2.0, 3.0):  # encode the tick number in the x command
        hist = obs.push(np.array([k, 0, 0]), np.zeros(3), np.zeros(3), np.array(c.default_joint_pos), z)
    firsts = hist.reshape(3, 66)[:, 0] / 2.0
    assert list(firsts) == ([3.0, 2.0, 1.0] if order == "newest_first" else [1.0, 2.0, 3.0])


def test_first_push_fills_history(h1):
    obs = Observer(PolicyContract.for_robot(h1))
    hist = obs.push(np.array([0.5, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(19), np.zeros(19)).reshape(6, 66)
    assert np.all(hist[:, 0] == 1.0)


def test_last_action_is_clipped_raw_output(h1):
    c = dataclasses.replace(PolicyContract.for_robot(h1), action_clip=2.0)
    obs = Observer(c)
    raw = np.full(19, 7.0, dtype=np.float32)
    raw[4] = -0.5
    assert ActionMap(c, h1).targets(raw, record_into=obs.last_action) is not None
    step = obs.one_step_obs(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(19), np.zeros(19))
    assert step[-19:][4] == -0.5 and np.all(np.delete(step[-19:], 4) == 2.0)


def test_non_finite_action_gives_no_targets_and_is_not_recorded(h1):
    c = PolicyContract.for_robot(h1)
    obs, amap = Observer(c), ActionMap(c, h1)
    for bad in (np.nan, np.inf):
        raw = np.zeros(19, dtype=np.float32)
        raw[7] = bad
        assert amap.targets(raw, record_into=obs.last_action) is None
        assert np.all(obs.last_action == 0.0)


def test_observer_gathers_policy_joints_from_hardware_order(h1):
    c = PolicyContract.for_robot(h1)
    rng = np.random.default_rng(4)
    perm = rng.permutation(19)  # hardware[perm[k]] is policy joint k
    q, dq = rng.normal(size=19), rng.normal(size=19)
    q_hw, dq_hw = np.empty(19), np.empty(19)
    q_hw[perm], dq_hw[perm] = q, dq
    args = (np.array([0.3, 0.1, -0.2], dtype=np.float32), rng.normal(size=3), rng.normal(size=3))
    want = Observer(c).one_step_obs(*args, q, dq).copy()
    assert np.array_equal(Observer(c, perm).one_step_obs(*args, q_hw, dq_hw), want)


def test_non_finite_history_is_flagged_until_it_leaves_the_window(h1):
    c = dataclasses.replace(PolicyContract.for_robot(h1), history_length=3)
    obs, z = Observer(c), np.zeros(19)
    cmd = np.zeros(3, dtype=np.float32)
    obs.push(cmd, z[:3], z[:3], z, z)
    assert obs.finite
    bad = z.copy()
    bad[2] = np.nan
    flags = [obs.push(cmd, z[:3], z[:3], bad if k == 0 else z, z) is not None and obs.finite for k in range(5)]
    assert flags == [False, False, False, True, True]  # the nan step stays in the 3-step history for 3 ticks


def test_action_targets_clip_and_soft_limits(h1):
    c = dataclasses.replace(PolicyContract.for_robot(h1), action_clip=4.0)
    amap = ActionMap(c, h1)
    raw = np.zeros(19)
    assert np.allclose(amap.targets(raw), c.default_joint_pos)
    raw[3] = 2.0  # left knee: 0.8 + 0.25 * 2 = 1.3, inside the limits
    assert amap.targets(raw)[3] == pytest.approx(1.3)
    raw[3] = 1000.0  # clipped to 4 -> 1.8, inside
    assert amap.targets(raw)[3] == pytest.approx(1.8)
    raw[0] = 100.0  # hip yaw 0 + 0.25 * 4 = 1.0 > 0.43 - margin
    assert amap.targets(raw)[0] == pytest.approx(0.43 - h1.safety.soft_limit_margin)


def test_joint_map_by_name(h1):
    m = JointMap(h1.joint_names, h1.policy.joints)
    hw = np.arange(len(h1.joint_names), dtype=float)
    pol = m.gather(hw)
    # left_hip_yaw_joint (policy 0) is hardware motor 7, which is index 7 among the named slots
    assert h1.joint_names[int(pol[0])] == "left_hip_yaw_joint"
    back = np.zeros_like(hw)
    m.scatter(pol, back)
    assert np.array_equal(back, hw)

"""The batched environment: shapes, the emulator's PD law, observations as the daemon builds
them, terrain tiles and their height map."""
import math

import mujoco
import numpy as np
import pytest

from pimd.drivers.base import JointCommand
from pimd.drivers.emulator import Emulator, EmulatorConfig
from pimd.observation import Observer
from pimd.robot_config import load_robot_config
from pimd.terrain import make_terrain
from pimd.train.config import EnvConfig
from pimd.train.env import TrainEnv
from pimd.train.physics import MujocoRollout
from pimd.train.tiles import TileParams, build_terrain_world
from pimd.train.world import build_train_world


@pytest.fixture(scope="module")
def gr1_env():
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("flat"))
    env = TrainEnv(w, EnvConfig(num_envs=6, nthread=2), seed=1)
    yield env
    env.close()


def test_step_shapes(gr1_env):
    env = gr1_env
    o = env.reset_all()
    c = env.contract
    assert o.history.shape == (6, c.obs_history_dim) and o.history.dtype == np.float32
    assert o.heights.shape == (6, 96) and o.critic.shape == (6, env.critic_dim)
    st = env.step(np.zeros((6, env.n)))
    assert st.reward.shape == (6,) and st.done.dtype == bool and st.next_vel.shape == (6, 3)
    assert st.next_target.shape == (6, c.one_step_dim)
    assert np.all(np.isfinite(st.obs.history)) and np.all(st.reward >= 0)
    # newest first: the previous newest step moved one slot back
    assert np.array_equal(st.obs.history[:, c.one_step_dim:2 * c.one_step_dim], o.history[:, :c.one_step_dim])


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_pd_actuators_follow_the_emulator(robot):
    """Same start, same targets and gains: the training physics and the emulator agree."""
    cfg = load_robot_config(robot)
    w = build_train_world(cfg, build_terrain_world("flat"))
    emu = Emulator(cfg, make_terrain("flat"), EmulatorConfig(hoist=False))
    b = MujocoRollout(w, 1, 10, nthread=0)
    b.reset(np.arange(1), emu.data.qpos[None].copy(), emu.data.qvel[None].copy())
    rng = np.random.default_rng(0)
    target = {j: cfg.default_pose[j] + rng.uniform(-0.1, 0.1) for j in cfg.joint_names}
    gains = {j: (w.kp[k], w.kd[k]) for k, j in enumerate(w.joint_names)}
    names = cfg.joint_names
    cmd = JointCommand(q=np.array([target[j] for j in names]), dq=np.zeros(len(names)),
                       kp=np.array([gains[j][0] for j in names]), kd=np.array([gains[j][1] for j in names]),
                       tau_ff=np.zeros(len(names)))
    ctrl = np.array([target[j] for j in w.joint_names])[None, None, :].repeat(10, 1)
    for _ in range(10):
        emu.apply(cmd)
        emu.step_tick()
        b.step(ctrl, np.zeros((1, 6)))
    # equal up to the contact solver's tolerance (the emulator warm-starts it across ticks, rollout per period)
    assert np.abs(b.qpos()[0] - emu.data.qpos).max() < 1e-5
    # and the torque law itself, at a random state: clip(kp (q* - q) - kd dq, +-effort)
    m, d = w.model, mujoco.MjData(w.model)
    d.qpos[:] = w.qpos0
    d.qpos[w.qpos_adr] += rng.uniform(-0.3, 0.3, m.nu)
    d.qvel[w.dof_adr] = rng.uniform(-3, 3, m.nu)
    d.ctrl[:] = w.default_q
    mujoco.mj_forward(m, d)
    want = np.clip(w.kp * (w.default_q - d.qpos[w.qpos_adr]) - w.kd * d.qvel[w.dof_adr], -w.effort, w.effort)
    assert np.allclose(d.actuator_force, want, atol=1e-9)
    assert np.allclose(w.effort, [cfg.limits[j].effort for j in w.joint_names])
    b.close()


def test_observation_matches_the_daemons_observer(gr1_env):
    env = gr1_env
    env.reset_all()
    env.step(np.full((6, env.n), 0.1))
    kin = env._kinematics()
    obs = Observer(env.contract)
    obs.last_action[:] = env.actions[0]
    want = obs.one_step_obs(env.commands[0], kin["ang_vel"][0], kin["gravity"][0], kin["q"][0], kin["dq"][0])
    got = env._one_step(kin, noise=False)[0]
    assert np.allclose(got, want, atol=1e-6)
    z = env.terrain_heights(kin, noisy=False)[0]
    assert np.allclose(env._encode(z[None], kin["pos"][:1, 2])[0], env.grid.encode(z, kin["pos"][0, 2]), atol=1e-6)


def test_targets_respect_limits_and_action_curriculum(gr1_env):
    env = gr1_env
    env.action_range = 0.0
    q = env.targets(np.full((1, env.n), 50.0))[0]
    j = env.curriculum_joints
    names = env.contract.joint_names
    assert {names[k] for k in j} >= {"waist_yaw", "l_shoulder_pitch", "r_elbow_pitch"}
    assert np.allclose(q[j], env.default[j])  # arm and waist held at zero range
    legs = np.setdiff1d(np.arange(env.n), j)
    assert np.all(q[legs] <= env.target_hi[legs] + 1e-12) and np.any(q[legs] > env.default[legs])
    env.action_range = 1.0
    assert np.all(env.targets(np.full((1, env.n), 50.0))[0] == env.target_hi)


def test_curriculum_tiles_and_heightmap():
    p = TileParams()
    tw = build_terrain_world("curriculum", levels=3, params=p)
    hm = tw.heightmap
    k = tw.kinds.index("stairs_up")
    cx, cy = (k + 0.5) * p.size, (2 + 0.5) * p.size  # hardest level: rise 0.23 m
    x = cx + p.centre_half + p.stair_tread * np.array([0.5, 1.5, 2.5])
    assert np.allclose(hm.height(x, np.full(3, cy)), [0.23, 0.46, 0.69], atol=1e-6)
    k = tw.kinds.index("slope_up")
    cx = (k + 0.5) * p.size
    xs = cx + p.centre_half + np.array([0.5, 1.5])
    want = np.array([0.5, 1.5]) * math.tan(math.radians(25.0))
    assert np.allclose(hm.height(xs, np.full(2, cy)), want, atol=0.02)
    k = tw.kinds.index("gap")
    cx = (k + 0.5) * p.size
    assert hm.height(np.array([cx]), np.array([cy]))[0] == pytest.approx(p.gap_depth)
    assert hm.height(np.array([cx + p.centre_half + 0.3]), np.array([cy]))[0] == 0.0  # inside the 0.6 m gap
    # the compiled world's geoms agree with the raster: a ray down at a stair tread hits its top
    w = build_train_world(load_robot_config("h1"), tw)
    d = mujoco.MjData(w.model)
    mujoco.mj_forward(w.model, d)
    k = tw.kinds.index("stairs_up")
    pt = np.array([(k + 0.5) * p.size + p.centre_half + 0.45, cy, 5.0])
    gid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(w.model, d, pt, np.array([0.0, 0.0, -1.0]), np.array([0, 0, 1, 0, 0, 0], dtype=np.uint8), 1, -1, gid)
    assert 5.0 - dist == pytest.approx(float(hm.height(pt[:1], pt[1:2])[0]), abs=1e-6)


def test_stand_gains_go_into_the_world_and_the_contract():
    from pimd.contract import PolicyContract
    cfg = load_robot_config("gr1")
    c = PolicyContract.for_robot(cfg, "pim", gains="stand")
    w = build_train_world(cfg, build_terrain_world("flat"), c)
    pa = w.policy_act
    assert np.allclose(w.kp[pa], [cfg.stand.kp[j] for j in c.joint_names])
    assert np.allclose(w.kd[pa], [cfg.stand.kd[j] for j in c.joint_names])
    assert tuple(w.kp[pa]) == c.kp


@pytest.mark.parametrize("p_hole", [0.0, 0.3, 1.0])
def test_height_holes_are_filled_as_the_daemon_fills_the_map(p_hole):
    """With every other noise term off, a hole reads the lowest measured height within the daemon's fill
    square (FillConfig.neighbourhood_m), else the nearest measured one (all holes: their mean), and every
    other cell reads the terrain."""
    import dataclasses

    from pimd.perception.sampler import FillConfig
    from pimd.train.config import HeightNoiseConfig
    w = build_train_world(load_robot_config("h1"), build_terrain_world("curriculum", levels=3))
    hn = HeightNoiseConfig(z_offset=0.0, xy_offset=0.0, jitter=0.0, dilation_radius=0.0, hole_probability=p_hole)
    env = TrainEnv(w, dataclasses.replace(EnvConfig(), num_envs=14, nthread=0, terrain="curriculum", height_noise=hn), seed=2)
    env.level[:] = 2
    env._reset(np.arange(14), curriculum=False)
    kin = env._kinematics()
    clean = env.terrain_heights(kin, noisy=False)
    state = env.rng.bit_generator.state
    noisy = env.terrain_heights(kin, noisy=True)
    env.rng.bit_generator.state = state  # the same draws again (the jitter's, then the holes'): which cells were holes
    env.rng.uniform(-hn.jitter, hn.jitter, clean.shape)
    holes = env.rng.random(clean.shape) < p_hole
    env.close()
    assert clean.std(axis=1).max() > 0.02  # tile edges under some of the robots: rows are not flat
    assert np.allclose(noisy[~holes], clean[~holes], atol=1e-6)  # the noisy path samples in float64
    if p_hole == 1.0:
        assert np.allclose(noisy, clean.mean(1, keepdims=True), atol=1e-12)
        return
    xy = env.grid.points()
    r = FillConfig().neighbourhood_m
    for e, i in zip(*np.nonzero(holes)):
        kept = ~holes[e]
        near = kept & (np.abs(xy - xy[i]) <= r + 1e-9).all(1)
        want = clean[e, near].min() if near.any() else clean[e, kept][np.argmin(np.hypot(*(xy[kept] - xy[i]).T))]
        assert noisy[e, i] == pytest.approx(want, abs=1e-6)
    assert holes.sum() > 20 or p_hole == 0.0


def test_first_episodes_time_out_at_spread_steps_then_at_the_full_length():
    """HIMLoco's random initial episode length: the batch's first time-outs are spread, not one iteration."""
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("flat"))
    env = TrainEnv(w, EnvConfig(num_envs=8, nthread=0, episode_s=0.2), seed=3)  # 10 steps
    try:
        env.reset_all()
        first = env.episode_limit.copy()
        assert 1 <= first.min() and first.max() <= env.max_len == 10 and len(set(first)) > 2
        ended_at = np.zeros(8, dtype=int)
        hold = np.zeros((8, env.n))
        for t in range(1, 11):
            st = env.step(hold)
            newly = st.done & (ended_at == 0)
            assert (st.timeout[newly] | (first[newly] > t)).all()
            ended_at[newly] = t
        timed_out = ended_at == first  # the ones that did not fall first
        assert timed_out.sum() > 2 and (env.episode_limit == env.max_len).all()
    finally:
        env.close()
    off = TrainEnv(w, EnvConfig(num_envs=4, nthread=0, random_initial_episode_len=False), seed=3)
    off.reset_all()
    assert (off.episode_limit == off.max_len).all()
    off.close()

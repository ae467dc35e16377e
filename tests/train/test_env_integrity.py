"""What a long run relies on without seeing it: torques read from the right joints, a blown-up env
ended without poisoning the batch, the history in the contract's order, nothing carried across a
reset, and a mirrored robot seeing exactly the mirrored observations."""
import dataclasses

import mujoco
import numpy as np
import pytest

from pimd.errors import ConfigError
from pimd.robot_config import load_robot_config
from pimd.train import rewards as R
from pimd.train.config import EnvConfig, HeightNoiseConfig, ObsNoiseConfig, RandomizationConfig
from pimd.train.env import TrainEnv
from pimd.train.mirror import joint_mirror
from pimd.train.tiles import build_terrain_world
from pimd.train.world import build_train_world


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_torque_sensors_are_in_actuator_order(robot):
    """The rewards index the torque columns by actuator (H1's config order is another order)."""
    w = build_train_world(load_robot_config(robot), build_terrain_world("flat"))
    m, d = w.model, mujoco.MjData(w.model)
    d.qpos[:] = w.qpos0
    d.qpos[w.qpos_adr] += np.random.default_rng(0).uniform(-0.2, 0.2, m.nu)
    d.ctrl[:] = w.default_q
    mujoco.mj_forward(m, d)
    assert np.allclose(d.sensordata[w.sensors.torque], d.actuator_force, atol=1e-9)
    assert np.abs(d.actuator_force).min() > 0  # every joint pushed: a swap would show


@pytest.mark.parametrize("qvel", [np.nan, 1e12])
def test_a_blown_up_env_ends_and_its_step_is_finite(qvel):
    """NaN (MuJoCo Warp) or a huge velocity (CPU MuJoCo, which would silently restart it at the
    model's qpos0): the env is ended, and its reward and estimator targets stay finite."""
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("flat"))
    env = TrainEnv(w, EnvConfig(num_envs=2, nthread=0), seed=0)
    env.reset_all()
    v = env.backend.qvel().copy()
    v[1, 6:] = qvel
    env.backend.reset(np.arange(2), env.backend.qpos().copy(), v)
    st = env.step(np.zeros((2, env.n)))
    env.close()
    assert list(st.done) == [False, True] and not st.timeout[1]
    assert np.isfinite(st.reward).all() and np.isfinite(st.next_vel).all() and np.isfinite(st.next_target).all()
    assert all(np.isfinite(ret) for ret, _ in env.finished)
    assert np.isfinite(st.obs.history).all() and np.isfinite(st.obs.critic).all()
    h = st.obs.history[1].reshape(env.H, env.one_step)  # the new episode's history: its first step, H times
    assert (h == h[0]).all()


def test_history_follows_the_contracts_order():
    robot = load_robot_config("gr1")
    w = build_train_world(robot, build_terrain_world("flat"))
    w = dataclasses.replace(w, contract=dataclasses.replace(w.contract, history_order="newest_last"))
    env = TrainEnv(w, EnvConfig(num_envs=2, nthread=0), seed=0)
    o0 = env.reset_all().history
    o1 = env.step(np.full((2, env.n), 0.3)).obs.history
    kin = env._kinematics()
    env.close()
    d, H = env.one_step, env.H
    newest = o1[:, (H - 1) * d:]
    assert np.allclose(newest[:, -env.n:], 0.3)  # the step just taken carries its action
    assert np.array_equal(o1[:, (H - 2) * d:(H - 1) * d], o0[:, (H - 1) * d:])  # the old newest moved back one
    assert np.allclose(newest, env._one_step(kin, noise=False), atol=0.2)  # only the observation noise apart


def test_a_reset_clears_the_push():
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("flat"))
    env = TrainEnv(w, EnvConfig(num_envs=2, nthread=0), seed=0)
    env.reset_all()
    env.push_force[:] = [100.0, 50.0, 0.0]
    env.push_left[:] = 5
    env._reset(np.array([1]))
    env.close()
    assert np.all(env.push_force[1] == 0) and np.all(env.push_force[0] == [100.0, 50.0, 0.0])


def test_a_physics_step_that_misses_the_contracts_period_is_refused():
    """legged_gym's 0.005 s with the contract's decimation 10 would train a 20 Hz policy labelled 50 Hz."""
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("flat"), timestep=0.005)
    with pytest.raises(ConfigError, match=r"physics_dt 0.005: 10 physics steps .* 0.05 s, .* 0.02 s \(use 0.002\)"):
        TrainEnv(w, EnvConfig(num_envs=2, nthread=0))


def _mirror_symmetric(robot, tmp_path):
    """The robot with its vendor's small left/right asymmetries (H1's torso COM 2.8 mm off the
    mid-plane, GR-1's left and right thigh inertials, its head 1 mm off it) taken out: each right
    body carries its left twin's inertial mirrored, each mid-plane body its own on the plane (frame
    and COM), with ixy, iyz 0."""
    left, right = ("left_", "right_") if robot.robot == "h1" else ("l_", "r_")
    spec = mujoco.MjSpec.from_file(str(robot.model_path))
    for b in spec.bodies[1:]:
        if b.name.startswith(right):
            src = spec.body(left + b.name[len(right):])
            b.mass, b.ipos, b.fullinertia = src.mass, src.ipos * [1, -1, 1], src.fullinertia * [1, 1, 1, -1, 1, -1]
        elif not b.name.startswith(left):
            b.pos, b.ipos, b.fullinertia = b.pos * [1, 0, 1], b.ipos * [1, 0, 1], b.fullinertia * [1, 1, 1, 0, 1, 0]
    path = tmp_path / f"{robot.robot}_symmetric.xml"
    path.write_text(spec.to_xml())
    return dataclasses.replace(robot, model=dataclasses.replace(robot.model, file=str(path)))


def _mirrored_pair(w, terrain, rng):
    """A random state on a stairs tile and its mirror image about the tile's x-z plane."""
    cx, cy = terrain.tile_centre(np.array([1]), np.array([terrain.kinds.index("stairs_up")]))
    q, v = w.qpos0.copy(), np.zeros(w.model.nv)
    q[:2] = cx[0] + 0.7, cy[0] + 0.3
    mujoco.mju_euler2Quat(q[3:7], np.array([0.05, 0.03, 0.4]), "xyz")
    q[w.qpos_adr] += rng.uniform(-0.1, 0.1, w.model.nu)
    v[:6] = rng.uniform(-0.5, 0.5, 6)
    v[w.dof_adr] = rng.uniform(-1, 1, w.model.nu)
    mq, mv = q.copy(), v.copy()
    mq[1] = 2 * cy[0] - q[1]
    mq[3:7] = q[3] * np.array([1, 0, 0, 0.0]) + q[4:7] @ np.array([[0, -1, 0, 0.0], [0, 0, 1, 0], [0, 0, 0, -1]])
    mv[:3] *= [1, -1, 1]  # world linear velocity
    mv[3:6] *= [-1, 1, -1]  # body angular velocity (a pseudovector)
    perm, sign = joint_mirror(w.model, w.joint_names)  # every actuated joint, held ones too
    mq[w.qpos_adr] = sign * q[w.qpos_adr][perm]
    mv[w.dof_adr] = sign * v[w.dof_adr][perm]
    return np.stack([q, mq]), np.stack([v, mv])


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_a_mirrored_robot_sees_the_mirrored_observations(robot, tmp_path):
    """G_o^n, G_o^p and the critic's mirror against physics: the mirrored state's observations, and after
    one step with mirrored actions its next observations, estimator targets and rewards."""
    terrain = build_terrain_world("curriculum", levels=2)
    w = build_train_world(_mirror_symmetric(load_robot_config(robot), tmp_path), terrain)
    off = RandomizationConfig(delay_substeps=(0, 0), motor_strength=(1, 1), added_mass=(0, 0), friction=(1, 1))
    cfg = EnvConfig(num_envs=2, nthread=0, terrain="curriculum", terrain_levels=2, randomization=off,
                    obs_noise=ObsNoiseConfig(0, 0, 0, 0), height_noise=HeightNoiseConfig(0, 0, 0, 0, 0, 0))
    env = TrainEnv(w, cfg, seed=0)
    env.reset_all()
    m, rng = env.mirror, np.random.default_rng(1)
    qpos, qvel = _mirrored_pair(w, terrain, rng)
    env.backend.reset(np.arange(2), qpos, qvel)
    env.commands[:] = [[0.5, 0.2, 0.3], [0.5, -0.2, -0.3]]
    env.fresh[:] = True
    o = env._observe(env._kinematics())
    assert np.ptp(o.heights[0]) > 0.1  # the stairs are under the robot
    for a, b in ((m.history(o.history[:1]), o.history[1:]), (m.heights(o.heights[:1]), o.heights[1:]),
                 (m.critic(o.critic[:1]), o.critic[1:])):
        assert np.allclose(a, b, atol=1e-5)
    a0 = rng.uniform(-0.5, 0.5, (1, env.n))
    st = env.step(np.concatenate([a0, m.actions(a0)]))
    rs = env._reward_state(env._kinematics(), env.targets(env.actions))
    env.close()
    assert np.allclose(m.history(st.obs.history[:1]), st.obs.history[1:], atol=1e-4)
    assert np.allclose(m.critic(st.obs.critic[:1]), st.obs.critic[1:], atol=1e-4)
    assert np.allclose(st.next_vel[0] * [1, -1, 1], st.next_vel[1], atol=1e-6)
    for name, fn in R.TERMS.items():
        t = fn(rs, env.rparams)
        assert t[0] == pytest.approx(t[1], rel=1e-4, abs=1e-8), name

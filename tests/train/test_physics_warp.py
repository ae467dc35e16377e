"""MuJoCo Warp as the training physics, on Warp's CPU device: the same physics as the CPU
rollout backend, states that repeat a period exactly, exact resume, clear errors.
(The first test in a fresh machine compiles Warp's kernels: about a minute on 2 cores.)"""
import dataclasses

import numpy as np
import pytest

from pimd.errors import PimdError
from pimd.robot_config import load_robot_config
from pimd.train.cli import main
from pimd.train.config import EnvConfig, PpoConfig, TrainConfig
from pimd.train.env import TrainEnv
from pimd.train.physics import MujocoRollout
from pimd.train.physics_warp import WarpBackend
from pimd.train.runner import Runner
from pimd.train.tiles import build_terrain_world
from pimd.train.world import build_train_world

pytest.importorskip("mujoco_warp")  # the '.[warp]' extra (the test extra includes it)
N, SUBSTEPS = 3, 10


@pytest.fixture(scope="module")
def world():
    return build_train_world(load_robot_config("gr1"), build_terrain_world("flat"))


def randomised(backend, world, rng):
    """Every env its own start, friction, added mass and motor strengths."""
    q0 = np.tile(world.qpos0, (N, 1))
    q0[:, world.qpos_adr] += rng.uniform(-0.02, 0.02, (N, world.model.nu))
    backend.reset(np.arange(N), q0, np.zeros((N, world.model.nv)))
    backend.set_params(np.arange(N), np.array([0.4, 1.0, 1.25]), np.array([-1.0, 0.0, 3.0]),
                       rng.uniform(0.9, 1.1, (N, world.model.nu)))


def period_inputs(world, rng):
    """New targets (env 1's arriving 2 substeps late) and a push on env 1."""
    ctrl = np.repeat((world.default_q + rng.uniform(-0.1, 0.1, (N, world.model.nu)))[:, None], SUBSTEPS, 1)
    ctrl[1, :2] = world.default_q
    xfrc = np.zeros((N, 6))
    xfrc[1, :2] = [100.0, -40.0]
    return ctrl, xfrc


def test_same_physics_as_the_cpu_rollout(world):
    cpu, gpu = MujocoRollout(world, N, SUBSTEPS, nthread=0), WarpBackend(world, N, SUBSTEPS, device="cpu")
    shared = WarpBackend(world, N, SUBSTEPS, device="cpu")  # every world given env 0's parameters
    for b in (cpu, gpu, shared):
        randomised(b, world, np.random.default_rng(0))
    shared.set_params(np.arange(N), np.full(N, 0.4), np.full(N, -1.0), np.tile(shared.params["actuator_gainprm"][0, :, 0] / world.kp, (N, 1)))
    rng = np.random.default_rng(1)
    for _ in range(5):
        ctrl, xfrc = period_inputs(world, rng)
        for b in (cpu, gpu, shared):
            b.step(ctrl, xfrc)
        # Warp computes in float32 and warm-starts its solver across periods; MuJoCo's rollout in float64, cold.
        # The README's figures: 3e-6 m (rad) in joint positions, 0.3 N in foot forces (measured here on the
        # vendors' figures' GR-1: at most 1.9e-6 and 0.21 N, the pushed env's foot, over the 5 periods)
        assert np.abs(cpu.qpos() - gpu.qpos()).max() < 3e-6
        assert np.abs(cpu.qvel() - gpu.qvel()).max() < 1e-3
        assert np.abs(cpu.sensors() - gpu.sensors()).max() < 0.3  # N and N m, next to ~400 N foot loads
    assert gpu.sensors().shape == (N, world.model.nsensordata)
    # the comparison sees each world's own parameters: with env 0's everywhere, envs 1 and 2 leave it
    off = np.abs(cpu.sensors() - shared.sensors()).max(1)
    assert off[0] < 1.0 and off[1] > 10.0 and off[2] > 10.0
    for b in (cpu, gpu, shared):
        b.close()


def test_state_repeats_a_period_exactly(world):
    a = WarpBackend(world, N, SUBSTEPS, device="cpu")
    randomised(a, world, np.random.default_rng(2))
    rng = np.random.default_rng(3)
    for _ in range(2):
        a.step(*period_inputs(world, rng))
    start, inputs = a.get_state(), period_inputs(world, rng)
    a.step(*inputs)
    after, sensors = a.get_state(), a.sensors().copy()
    a.set_state(start)
    assert np.array_equal(a.qpos(), start[:, 1:1 + world.model.nq])
    a.step(*inputs)
    assert np.array_equal(a.get_state(), after) and np.array_equal(a.sensors(), sensors)
    b = WarpBackend(world, N, SUBSTEPS, device="cpu")  # a new backend given the state and parameters
    randomised(b, world, np.random.default_rng(2))
    b.set_state(start)
    b.step(*inputs)
    assert np.array_equal(b.get_state(), after)
    # a reset puts only the chosen envs at the given state (to Warp's float32), at time 0
    q = np.tile(world.qpos0, (1, 1))
    q[0, 2] += 0.05
    b.reset(np.array([1]), q, np.zeros((1, world.model.nv)))
    st = b.get_state()
    assert np.array_equal(b.qpos()[1], q[0].astype(np.float32)) and st[1, 0] == 0.0
    assert np.array_equal(st[[0, 2]], after[[0, 2]])
    with pytest.raises(PimdError, match=r"state has shape \(3, 10\)"):
        b.set_state(np.zeros((N, 10)))
    a.close()
    b.close()


def test_overflowing_buffers_is_an_error_that_names_the_limit(world):
    b = WarpBackend(world, N, SUBSTEPS, device="cpu", njmax=8)  # a standing robot's contacts need more rows
    with pytest.raises(PimdError, match=r"world 0 overflowed .*NEFC.*env\.warp_njmax \(8\)"):
        b.step(*period_inputs(world, np.random.default_rng(0)))
    b.close()


def test_unknown_device_is_a_one_line_error(world, tmp_path, capsys):
    with pytest.raises(PimdError, match=r"env.warp_device 'cuda:7': not a Warp device on this machine \(it has cpu"):
        WarpBackend(world, N, SUBSTEPS, device="cuda:7")
    code = main(["--robot", "gr1", "--num-envs", "4", "--iterations", "1", "--out", str(tmp_path),
                 "--set", "env.physics=warp", "--set", "env.warp_device=cuda:7"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "env.warp_device 'cuda:7'" in err


def test_training_on_warp_resumes_exactly(tmp_path):
    cfg = TrainConfig(robot="gr1", seed=4, save_interval=0,
                      env=dataclasses.replace(EnvConfig(), num_envs=4, physics="warp", warp_device="cpu"),
                      ppo=dataclasses.replace(PpoConfig(), steps_per_env=6))
    a = Runner(cfg, tmp_path / "a", log=False)
    a.learn(1)
    ck = a.save(tmp_path / "a" / "one.pt")
    a.learn(1)
    c = Runner.resume(ck, tmp_path / "c", log=False)
    assert c.cfg.env.physics == "warp"
    c.learn(1)
    assert np.isfinite(c.last["surrogate"]) and c.last["surrogate"] == a.last["surrogate"]
    sa, sc = a.model.state_dict(), c.model.state_dict()
    assert all(np.array_equal(sa[k].numpy(), sc[k].numpy()) for k in sa)
    assert np.array_equal(a.env.backend.get_state(), c.env.backend.get_state())
    a.close()
    c.close()


def test_the_environment_on_every_terrain_kind_agrees_with_the_cpu_rollout():
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("curriculum", levels=4))
    envs = [TrainEnv(w, dataclasses.replace(EnvConfig(), num_envs=7, terrain="curriculum", terrain_levels=4,
                                            init_level_max=3, physics=p, warp_device="cpu"), seed=2)
            for p in ("mujoco", "warp")]
    for e in envs:
        e.reset_all()
    assert list(envs[0].kind) == list(range(7)) and envs[0].level.max() == 3  # every kind, up to level 3
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.normal(0.0, 0.3, (7, envs[0].n))
        cpu, gpu = (e.step(a) for e in envs)
        diff = np.abs(cpu.obs.history - gpu.obs.history).max(1)
        # MuJoCo Warp's box collisions place foot-on-step-edge contacts a little differently: the stairs-down
        # and gap envs (kinds 4 and 6, feet at tile edges) drift apart by up to ~7e-2 in 5 steps (GR-1 from
        # Fourier's URDF; ~2e-2 on the earlier box model), the rest by < 1e-3
        assert diff.max() < 0.1 and np.delete(diff, [4, 6]).max() < 1e-3
        assert np.mean(np.abs(cpu.obs.heights - gpu.obs.heights) < 1e-3) > 0.99  # edges can flip a cell
        assert np.abs(cpu.reward - gpu.reward).max() < 0.01 and np.array_equal(cpu.done, gpu.done)
    for e in envs:
        e.close()

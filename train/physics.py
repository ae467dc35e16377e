"""Batched physics behind a small interface, so a GPU engine (MJX, MuJoCo Warp) can take the
place of CPU MuJoCo without touching the environment (`WarpBackend` in physics_warp.py).

`MujocoRollout` steps every environment for one control period per call with `mujoco.rollout`
on a persistent thread pool: the whole batch in one C call, no Python per environment. Each
environment has its own MjModel copy so friction, added mass and motor strength can differ."""
from __future__ import annotations

import copy
from typing import Protocol

import mujoco
import numpy as np
from mujoco import rollout

from pimd.train.config import EnvConfig
from pimd.train.world import TrainWorld

_STATE = mujoco.mjtState
CONTROL_SPEC = _STATE.mjSTATE_CTRL | _STATE.mjSTATE_XFRC_APPLIED


class PhysicsBackend(Protocol):
    num_envs: int
    substeps: int

    def reset(self, idx: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put environments idx at (qpos, qvel), time 0."""

    def step(self, ctrl: np.ndarray, xfrc: np.ndarray) -> None:
        """One control period: ctrl (N, substeps, nu) targets, xfrc (N, 6) force/torque on the base."""

    def qpos(self) -> np.ndarray: ...

    def qvel(self) -> np.ndarray: ...

    def sensors(self) -> np.ndarray:
        """(N, nsensordata) of the period's last physics step."""

    def set_params(self, idx: np.ndarray, friction: np.ndarray, added_mass: np.ndarray, strength: np.ndarray) -> None:
        """Per-environment randomisation: friction (k,), base added mass (k,), motor strength (k, nu)."""

    def get_state(self) -> np.ndarray: ...

    def set_state(self, state: np.ndarray) -> None: ...

    def close(self) -> None: ...


class MujocoRollout:
    def __init__(self, world: TrainWorld, num_envs: int, substeps: int, nthread: int = 2):
        m = world.model
        self.world, self.num_envs, self.substeps = world, num_envs, substeps
        self.models = [copy.copy(m) for _ in range(num_envs)]
        for mm in self.models:
            # an unstable env must reach TrainEnv's non-finite/huge-state termination, not be silently restarted
            # by MuJoCo at the model's qpos0 (the world origin, zero joint angles) mid-episode. Only here: MuJoCo
            # Warp refuses the flag (it never resets a world itself)
            mm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        self.nthread = max(int(nthread), 0)
        self.datas = [mujoco.MjData(m) for _ in range(max(self.nthread, 1))]
        self.pool = rollout.Rollout(nthread=self.nthread)
        self.nstate = mujoco.mj_stateSize(m, _STATE.mjSTATE_FULLPHYSICS)
        self.qs, self.vs = world.state_slices()
        self.state = np.zeros((num_envs, self.nstate))
        self.state[:, self.qs] = world.qpos0
        self.nctrl = mujoco.mj_stateSize(m, CONTROL_SPEC)
        self.control = np.zeros((num_envs, substeps, self.nctrl))
        self.xfrc_col = m.nu + 6 * world.base_body
        self.out_state = np.zeros((num_envs, substeps, self.nstate))
        self.out_sensor = np.zeros((num_envs, substeps, m.nsensordata))
        self.nominal_mass = float(m.body_mass[world.base_body])
        self.chunk = max(1, num_envs // (max(self.nthread, 1) * 4))

    def reset(self, idx: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.state[idx] = 0.0
        self.state[idx, self.qs] = qpos
        self.state[idx, self.vs] = qvel

    def step(self, ctrl: np.ndarray, xfrc: np.ndarray) -> None:
        nu = self.world.model.nu
        self.control[:, :, :nu] = ctrl
        self.control[:, :, self.xfrc_col:self.xfrc_col + 6] = xfrc[:, None, :]
        self.pool.rollout(self.models, self.datas, self.state, self.control, control_spec=CONTROL_SPEC,
                          skip_checks=True, nstep=self.substeps, initial_warmstart=None,
                          state=self.out_state, sensordata=self.out_sensor, chunk_size=self.chunk)
        self.state[:] = self.out_state[:, -1]

    def qpos(self) -> np.ndarray:
        return self.state[:, self.qs]

    def qvel(self) -> np.ndarray:
        return self.state[:, self.vs]

    def sensors(self) -> np.ndarray:
        return self.out_sensor[:, -1]

    def set_params(self, idx: np.ndarray, friction: np.ndarray, added_mass: np.ndarray, strength: np.ndarray) -> None:
        w, base = self.world, self.world.base_body
        for k, i in enumerate(np.asarray(idx)):
            m = self.models[i]
            m.geom_friction[:, 0] = friction[k]  # MuJoCo uses the larger of two geoms' frictions: set both sides
            m.body_mass[base] = self.nominal_mass + added_mass[k]
            kp, kd = w.kp * strength[k], w.kd * strength[k]
            m.actuator_gainprm[:, 0] = kp
            m.actuator_biasprm[:, 1] = -kp
            m.actuator_biasprm[:, 2] = -kd

    def get_state(self) -> np.ndarray:
        return self.state.copy()

    def set_state(self, state: np.ndarray) -> None:
        self.state[:] = state

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool = None


def make_backend(world: TrainWorld, cfg: EnvConfig, substeps: int) -> PhysicsBackend:
    if cfg.physics == "warp":
        from pimd.train.physics_warp import WarpBackend  # optional dependency, imported only when asked for
        return WarpBackend(world, cfg.num_envs, substeps, cfg.warp_device, cfg.warp_nconmax, cfg.warp_njmax)
    return MujocoRollout(world, cfg.num_envs, substeps, cfg.nthread)

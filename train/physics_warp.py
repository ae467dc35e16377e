"""MuJoCo Warp as the batched physics: every environment one Warp world of one batched model,
the whole batch stepped by one kernel sequence per physics step. Built for an NVIDIA GPU; on
Warp's CPU device it is exact but far slower than `MujocoRollout` (tests and debugging only).

The environment stays in numpy: each control period uploads the targets and pushes once and
downloads positions, velocities and sensors once. Optional: `pip install '.[warp]'`."""
from __future__ import annotations

import mujoco
import numpy as np

from pimd.errors import PimdError
from pimd.train.config import EnvConfig
from pimd.train.world import TrainWorld

BATCHED = ("geom_friction", "body_mass", "actuator_gainprm", "actuator_biasprm")


def _import_warp():
    try:
        import warp as wp
        wp.config.log_level = wp.LOG_WARNING  # before warp initialises: no banner, no line per loaded kernel
        import mujoco_warp as mjw
    except ImportError as e:
        raise PimdError(f"env.physics 'warp': cannot import MuJoCo Warp ({e}); install it with pip install '.[warp]'") from None
    return wp, mjw


class WarpBackend:
    def __init__(self, world: TrainWorld, num_envs: int, substeps: int, device: str = EnvConfig.warp_device,
                 nconmax: int = EnvConfig.warp_nconmax, njmax: int = EnvConfig.warp_njmax):
        """nconmax: contacts per world in the shared pool (a world may take more); njmax: constraint rows
        per world (a hard cap). A standing or walking humanoid has 8-16 foot contacts."""
        wp, mjw = self.wp, self.mjw = _import_warp()
        names = [str(d) for d in wp.get_devices()]
        if device not in names:
            raise PimdError(f"env.warp_device '{device}': not a Warp device on this machine (it has {', '.join(names)})")
        m = world.model
        self.world, self.num_envs, self.substeps, self.device = world, num_envs, substeps, device
        self.nconmax, self.njmax = nconmax, njmax
        self.base = world.base_body
        d0 = mujoco.MjData(m)  # no mj_forward: no contacts yet, so the buffers are sized by the constants alone
        d0.qpos[:] = world.qpos0
        with wp.ScopedDevice(device):
            self.m = mjw.put_model(m, batch_sizes=dict.fromkeys(BATCHED, num_envs))
            self.m.opt.warn_overflow = 0  # overflows are checked after every period and raised, not printed
            self.d = mjw.put_data(m, d0, nworld=num_envs, nconmax=nconmax, njmax=njmax)
            self.ctrl = wp.zeros((substeps, num_envs, m.nu), dtype=float)
        # host copies of the randomised fields: set_params edits rows, then uploads the whole field
        self.params = {k: getattr(self.m, k).numpy().copy() for k in BATCHED}
        self.nominal_mass = float(m.body_mass[self.base])
        self.xfrc = np.zeros((num_envs, m.nbody, 6))
        self._pull()

    def _pull(self, sensors: bool = True) -> None:
        # float64 on the host, as MujocoRollout's: the environment's arithmetic does not depend on the backend
        d = self.d
        self._qpos, self._qvel = d.qpos.numpy().astype(np.float64), d.qvel.numpy().astype(np.float64)
        if sensors:
            self._sensors = d.sensordata.numpy().astype(np.float64)

    def _check_overflow(self) -> None:
        flags = self.d.overflow.numpy()
        if flags.any():
            w = int(np.flatnonzero(flags)[0])
            raise PimdError(f"MuJoCo Warp: world {w} overflowed its buffers ({self.mjw.OverflowType(int(flags[w])).name}): "
                            f"raise env.warp_njmax ({self.njmax}) or env.warp_nconmax ({self.nconmax})")

    def reset(self, idx: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        st = self.get_state()
        st[idx] = 0.0
        nq, nv = self.world.model.nq, self.world.model.nv
        st[idx, 1:1 + nq] = qpos
        st[idx, 1 + nq:1 + nq + nv] = qvel
        self.set_state(st)

    def step(self, ctrl: np.ndarray, xfrc: np.ndarray) -> None:
        wp, d = self.wp, self.d
        self.ctrl.assign(np.ascontiguousarray(np.swapaxes(ctrl, 0, 1)))
        self.xfrc[:, self.base] = xfrc
        d.xfrc_applied.assign(self.xfrc)
        with wp.ScopedDevice(self.device):
            for k in range(self.substeps):
                wp.copy(d.ctrl, self.ctrl[k])
                self.mjw.step(self.m, d)
        self._check_overflow()
        self._pull()

    def qpos(self) -> np.ndarray:
        return self._qpos

    def qvel(self) -> np.ndarray:
        return self._qvel

    def sensors(self) -> np.ndarray:
        return self._sensors

    def set_params(self, idx: np.ndarray, friction: np.ndarray, added_mass: np.ndarray, strength: np.ndarray) -> None:
        w, p = self.world, self.params
        idx = np.asarray(idx)
        p["geom_friction"][idx, :, 0] = np.asarray(friction)[:, None]
        p["body_mass"][idx, self.base] = self.nominal_mass + np.asarray(added_mass)
        kp, kd = w.kp * strength, w.kd * strength
        p["actuator_gainprm"][idx, :, 0] = kp
        p["actuator_biasprm"][idx, :, 1] = -kp
        p["actuator_biasprm"][idx, :, 2] = -kd
        for k in BATCHED:
            getattr(self.m, k).assign(p[k])

    def get_state(self) -> np.ndarray:
        """(N, 1 + nq + nv + na + nv): time, qpos, qvel, act and the solver's warm start, so that
        set_state then step repeats a period exactly (float64 holding Warp's float32 values)."""
        d = self.d
        return np.concatenate([d.time.numpy()[:, None], d.qpos.numpy(), d.qvel.numpy(), d.act.numpy(),
                               d.qacc_warmstart.numpy()], axis=1, dtype=np.float64)

    def set_state(self, state: np.ndarray) -> None:
        m, d = self.world.model, self.d
        if state.shape != (self.num_envs, 1 + m.nq + 2 * m.nv + m.na):
            raise PimdError(f"MuJoCo Warp state has shape {state.shape}: expected ({self.num_envs}, "
                            f"{1 + m.nq + 2 * m.nv + m.na})")
        cut = np.cumsum([1, m.nq, m.nv, m.na])
        t, q, v, a, w = np.split(state, cut, axis=1)
        d.time.assign(np.ascontiguousarray(t[:, 0]))
        for arr, x in ((d.qpos, q), (d.qvel, v), (d.act, a), (d.qacc_warmstart, w)):
            if x.size:
                arr.assign(np.ascontiguousarray(x))
        self._pull(sensors=False)  # sensors stay the last period's, as MujocoRollout's do

    def close(self) -> None:
        self.m = self.d = self.ctrl = None

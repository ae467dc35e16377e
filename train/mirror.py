"""Mirror operators about the robot's x-z plane (the seed's G_o^n, G_o^p, G_a).

Joints: each joint maps to its left/right partner (or itself) with a sign. The sign follows
from the model: mirroring a rotation about world axis a gives a rotation by the same angle about
-S a (S = diag(1, -1, 1)), so a partner whose axis is -S a keeps the sign (pitch joints) and one
whose axis is +S a flips it (roll and yaw joints). Observations: commands (vx, -vy, -wz), angular
velocity (-wx, wy, -wz), gravity (gx, -gy, gz), joint terms by the joint map, the gait clock half
a period on (-sin, -cos: the legs' phases swap). Heights: the grid's y index reversed."""
from __future__ import annotations

import re
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from pimd.contract import PolicyContract
from pimd.errors import ConfigError

_SIDES = ((r"^left_", "right_"), (r"^right_", "left_"), (r"^l_", "r_"), (r"^r_", "l_"))
_S = np.array([1.0, -1.0, 1.0])
# per-term mirror of a 3-vector, for the non-joint observation terms
VEC_SIGNS = {"commands": (1.0, -1.0, -1.0), "base_ang_vel": (-1.0, 1.0, -1.0), "projected_gravity": (1.0, -1.0, 1.0)}
LIN_SIGNS = (1.0, -1.0, 1.0)  # a linear velocity or force


def partner(name: str) -> str:
    for pat, rep in _SIDES:
        if re.match(pat, name):
            return re.sub(pat, rep, name)
    return name


def joint_mirror(model: mujoco.MjModel, joints: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign): mirrored[k] = sign[k] * values[perm[k]] for joint values in `joints` order."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    index = {j: k for k, j in enumerate(joints)}
    perm, sign = np.zeros(len(joints), dtype=np.int64), np.zeros(len(joints))
    for k, j in enumerate(joints):
        p = partner(j)
        if p not in index:
            raise ConfigError(f"mirror: joint '{j}' has no partner '{p}' among the policy joints")
        axes = []
        for name in (j, p):
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise ConfigError(f"mirror: model has no joint '{name}'")
            axes.append(data.xaxis[jid].copy())
        a, b = axes
        if np.allclose(b, -_S * a, atol=1e-6):
            s = 1.0
        elif np.allclose(b, _S * a, atol=1e-6):
            s = -1.0
        else:
            raise ConfigError(f"mirror: joints '{j}' and '{p}' have axes {a.round(3)} and {b.round(3)}: not mirror images")
        perm[k], sign[k] = index[p], s
    return perm, sign


@dataclass
class Mirror:
    """Index/sign tables for one-step observations, histories, heights, actions and critic obs."""

    act_perm: np.ndarray
    act_sign: np.ndarray
    step_perm: np.ndarray
    step_sign: np.ndarray
    height_perm: np.ndarray
    history_length: int
    critic_perm: np.ndarray | None = None
    critic_sign: np.ndarray | None = None

    @classmethod
    def build(cls, model: mujoco.MjModel, contract: PolicyContract) -> "Mirror":
        perm, sign = joint_mirror(model, contract.joint_names)
        sp, ss, start = [], [], 0
        for t in contract.obs_terms:
            if t.name == "gait_clock":
                sp += [start, start + 1]
                ss += [-1.0, -1.0]
            elif t.name in VEC_SIGNS:
                sp += list(range(start, start + 3))
                ss += list(VEC_SIGNS[t.name])
            else:
                sp += list(start + perm)
                ss += list(sign)
            start += t.dim
        g = contract.heights
        hp = np.arange(g.size).reshape(g.nx, g.ny)[:, ::-1].ravel() if g is not None else np.zeros(0, dtype=np.int64)
        return cls(perm, sign, np.array(sp), np.array(ss), hp, contract.history_length)

    def with_critic(self, perm: np.ndarray, sign: np.ndarray) -> "Mirror":
        self.critic_perm, self.critic_sign = perm, sign
        return self

    # --- applied to torch batches (rows) or numpy -------------------------------------------
    @staticmethod
    def _apply(x, perm, sign):
        if isinstance(x, torch.Tensor):
            return x[:, torch.as_tensor(perm, device=x.device)] * torch.as_tensor(sign, dtype=x.dtype, device=x.device)
        return x[..., perm] * sign.astype(x.dtype)

    def actions(self, a):
        return self._apply(a, self.act_perm, self.act_sign)

    def step(self, o):
        return self._apply(o, self.step_perm, self.step_sign)

    def history(self, h):
        n = len(self.step_perm)
        perm = np.concatenate([self.step_perm + k * n for k in range(self.history_length)])
        return self._apply(h, perm, np.tile(self.step_sign, self.history_length))

    def heights(self, h):
        return self._apply(h, self.height_perm, np.ones(len(self.height_perm)))

    def critic(self, c):
        return self._apply(c, self.critic_perm, self.critic_sign)

"""Each robot stands 30 s on flat ground under a plain joint PD at its default pose.

The robot is placed at the default pose with its soles on the floor and lowered onto it
quasi-statically (gravity ramps from 0 to g over 2 s, as a hoist would lower it): from a
zero-torque start under full gravity the knees buckle before the PD has built up its
torque, and the rebound tips H1, whose centre of mass sits about 1 cm behind its ankles
at this crouch, over its heels. Then 30 s at full gravity with tau = kp (q0 - q) - kd dq,
clipped at the effort limit, at 500 Hz (one PD update per 2 ms physics step).
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pimd.drivers.mujoco_world import build_world, bundled_model, spawn_qpos
from pimd.terrain import make_terrain

H1_POSE = {f"{s}_{j}": v for s in ("left", "right")
           for j, v in (("hip_pitch_joint", -0.4), ("knee_joint", 0.8), ("ankle_joint", -0.4))}
GR1_POSE = {
    **{f"{s}_{j}": v for s in "lr"
       for j, v in (("hip_pitch", -0.2618), ("knee_pitch", 0.5236), ("ankle_pitch", -0.28), ("elbow_pitch", -0.3))},
    "l_shoulder_roll": 0.2, "r_shoulder_roll": -0.2,
}
# Hold gains (kp N*m/rad, kd N*m*s/rad), matched to joint names by the first key they contain.
H1_GAINS = {
    "hip_yaw": (200, 5), "hip_roll": (300, 6), "hip_pitch": (1500, 20), "knee": (3000, 20), "ankle": (1500, 8),
    "torso": (300, 6), "shoulder": (80, 2), "elbow": (50, 1.5),
}
GR1_GAINS = {
    "hip_roll": (300, 8), "hip_yaw": (200, 6), "hip_pitch": (400, 10), "knee": (1000, 12),
    "ankle_pitch": (300, 5), "ankle_roll": (100, 3), "waist": (200, 5), "head": (20, 0.5),
    "shoulder": (60, 2), "elbow": (40, 1.5), "wrist": (15, 0.5),
}
ROBOTS = {"h1": ("pelvis", H1_POSE, H1_GAINS), "gr1_t1": ("base", GR1_POSE, GR1_GAINS),
          "gr1_t2": ("base", GR1_POSE, GR1_GAINS)}
RAMP_S, SETTLE_S, HOLD_S = 2.0, 1.0, 30.0


def gain_arrays(model: mujoco.MjModel, table: dict[str, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    kp, kd = np.zeros(model.nu), np.zeros(model.nu)
    for i in range(model.nu):
        name = model.actuator(i).name
        key = next(k for k in table if k in name)
        kp[i], kd[i] = table[key]
    return kp, kd


@pytest.mark.parametrize("name", ROBOTS)
def test_pd_stand_30s(name: str) -> None:
    base, pose, table = ROBOTS[name]
    terrain = make_terrain("flat")
    model = build_world(bundled_model(name), terrain)
    data = mujoco.MjData(model)
    data.qpos[:] = spawn_qpos(model, terrain, base, pose)
    mujoco.mj_forward(model, data)
    joints = model.actuator_trnid[:, 0]
    qadr, vadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
    q0 = data.qpos[qadr].copy()
    kp, kd = gain_arrays(model, table)
    limit = model.actuator_ctrlrange[:, 1]
    body = model.body(base).id
    dt = model.opt.timestep
    settled = None
    worst_dz = worst_tilt = 0.0
    for k in range(int((RAMP_S + SETTLE_S + HOLD_S) / dt)):
        t = k * dt
        model.opt.gravity[2] = -9.81 * min(1.0, t / RAMP_S)
        data.ctrl[:] = np.clip(kp * (q0 - data.qpos[qadr]) - kd * data.qvel[vadr], -limit, limit)
        mujoco.mj_step(model, data)
        if t >= RAMP_S + SETTLE_S:
            z = data.xpos[body][2]
            settled = z if settled is None else settled
            worst_dz = max(worst_dz, abs(z - settled))
            worst_tilt = max(worst_tilt, float(np.arccos(np.clip(data.xmat[body][8], -1.0, 1.0))))
    assert worst_dz < 0.05, f"{name}: base height moved {worst_dz:.3f} m from {settled:.3f} m"
    assert worst_tilt < 0.1, f"{name}: base tilted {worst_tilt:.3f} rad"

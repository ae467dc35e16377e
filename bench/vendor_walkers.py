"""The vendors' public walking policies on our MuJoCo models: distance and heading drift.

A plain MuJoCo loop after each vendor's own sim-to-sim script (observation, PD, 50 Hz policy),
not pimd: it measures the emulated robot, not the daemon. The policy files are input data
(never in this repository); give their paths:

    python bench/vendor_walkers.py h1 /work/shared/policies/unitree_rl_gym_h1/motion.pt --vx 0 0.5
    python bench/vendor_walkers.py gr1_t2 /work/shared/policies/fourier_gr1_walk/walk_model_jit.pt --vx 0 0.2

--model FILE runs another MJCF (joints matched by name). Prints one JSON line per command:
final x, y (m), heading drift (rad), and the time the base fell (None if it did not).
Joints the policy does not drive are held by PD at 0, rigid as in the vendors' training: H1 with
Unitree's deploy gains, GR-1 with 3x its stand gains (at 1x the upper body sags and it falls in 2 s).
"""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from pimd.drivers.mujoco_world import build_world, bundled_model, qpos_addresses, spawn_qpos
from pimd.robot_config import load_robot_config
from pimd.terrain import make_terrain

POLICY_DT = 0.02
FALL_HEIGHT = {"h1": 0.6, "gr1_t2": 0.55}  # base height (m) below which the robot has fallen


@dataclass(frozen=True)
class Walker:
    legs: tuple[str, ...]
    default: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    effort: tuple[float, ...] | None  # None: the model's actuator limits
    base: str


def _h1() -> Walker:  # unitree_rl_gym deploy_mujoco/configs/h1.yaml and the policy README
    legs = tuple(f"{s}_{j}" for s in ("left", "right") for j in
                 ("hip_yaw_joint", "hip_roll_joint", "hip_pitch_joint", "knee_joint", "ankle_joint"))
    return Walker(legs, (0, 0, -0.1, 0.3, -0.2) * 2, (150, 150, 150, 200, 40) * 2, (2, 2, 2, 4, 2) * 2, None, "pelvis")


def _gr1() -> Walker:  # Wiki-GRx-Mujoco GR1_mj_config.py, as in the policy README
    legs = tuple(f"{s}_{j}" for s in "lr" for j in ("hip_roll", "hip_yaw", "hip_pitch", "knee_pitch", "ankle_pitch"))
    kp = (57, 43, 114, 114, 15.3) * 2
    return Walker(legs, (0, 0, -0.2618, 0.5236, -0.2618) * 2, kp, tuple(k / 10 for k in kp),
                  (60, 45, 130, 130, 16) * 2, "base")


GR1_ACTION_LO = (-0.4391, -1.0491, -2.0991, -0.4391, -1.3991, -1.1391, -1.0491, -2.0991, -0.4391, -1.3991)
GR1_ACTION_HI = (1.1391, 1.0491, 1.0491, 2.2691, 0.8691, 0.4391, 1.0491, 1.0491, 2.2691, 0.8691)


def _held(robot: str, model: mujoco.MjModel, legs: tuple[str, ...]) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Joints the policy does not drive: names, hold targets, kp, kd."""
    names = [model.actuator(i).name for i in range(model.nu) if model.actuator(i).name not in legs]
    if robot == "h1":  # deploy_real_h1.yaml: torso 300/3, arms 100/100/50/50 with kd 2
        gains = {"torso": (300, 3), "shoulder_pitch": (100, 2), "shoulder_roll": (100, 2), "shoulder_yaw": (50, 2),
                 "elbow": (50, 2)}
        kp = [next(v[0] for k, v in gains.items() if k in n) for n in names]
        kd = [next(v[1] for k, v in gains.items() if k in n) for n in names]
        return names, np.zeros(len(names)), np.array(kp, float), np.array(kd, float)
    stand = load_robot_config("gr1", "T2").stand
    stiff = 3.0
    return (names, np.zeros(len(names)), stiff * np.array([stand.kp[n] for n in names]),
            stiff * np.array([stand.kd[n] for n in names]))


def run(robot: str, policy_path: str, model_path: str, vx: float, duration: float) -> dict:
    w = _h1() if robot == "h1" else _gr1()
    terrain = make_terrain("flat")
    m = build_world(model_path, terrain)
    d = mujoco.MjData(m)
    held, held_q0, held_kp, held_kd = _held(robot, m, w.legs)
    pose = dict(zip(w.legs, w.default)) | dict(zip(held, held_q0))
    d.qpos[:] = spawn_qpos(m, terrain, w.base, pose, clearance=0.005)
    mujoco.mj_forward(m, d)
    names = list(w.legs) + held
    qadr = qpos_addresses(m, names, "model")
    vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in names])
    act = np.array([m.actuator(n).id for n in names])
    kp = np.concatenate([w.kp, held_kp])
    kd = np.concatenate([w.kd, held_kd])
    limit = m.actuator_ctrlrange[act, 1].copy()
    if w.effort is not None:
        limit[:len(w.legs)] = np.minimum(limit[:len(w.legs)], w.effort)
    default = np.array(w.default)
    policy = torch.jit.load(policy_path)
    policy.eval()
    if hasattr(policy, "reset_memory"):
        policy.reset_memory()
    base = m.body(w.base).id
    decimation = round(POLICY_DT / m.opt.timestep)
    action = np.zeros(len(w.legs))
    target = np.concatenate([default, held_q0])
    fell = None
    n_legs = len(w.legs)
    for k in range(round(duration / POLICY_DT)):
        q, dq = d.qpos[qadr[:n_legs]] - default, d.qvel[vadr[:n_legs]]
        rot = d.xmat[base].reshape(3, 3)
        gyro = d.qvel[3:6].copy()  # free joint: angular velocity in the base frame
        gravity = rot.T @ np.array([0.0, 0.0, -1.0])
        if robot == "h1":
            phase = (k * POLICY_DT % 0.8) / 0.8
            obs = np.concatenate([gyro * 0.25, gravity, np.array([vx, 0.0, 0.0]) * (2, 2, 0.25), q, dq * 0.05, action,
                                  [math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase)]])
        else:
            obs = np.clip(np.concatenate([gyro, gravity, [vx, 0.0, 0.0], q, dq, action]), -100, 100)
        with torch.no_grad():
            action = policy(torch.tensor(obs, dtype=torch.float32)[None]).numpy()[0].astype(float)
        if robot == "h1":
            target[:n_legs] = default + 0.25 * action
        else:
            action = np.clip(action, GR1_ACTION_LO, GR1_ACTION_HI)
            target[:n_legs] = default + action
        for _ in range(decimation):
            tau = kp * (target - d.qpos[qadr]) - kd * d.qvel[vadr]
            d.ctrl[act] = np.clip(tau, -limit, limit)
            mujoco.mj_step(m, d)
        if fell is None and d.xpos[base][2] < FALL_HEIGHT[robot]:
            fell = round((k + 1) * POLICY_DT, 2)
            break
    rot = d.xmat[base].reshape(3, 3)
    return {"robot": robot, "model": str(model_path), "vx": vx, "duration_s": duration,
            "x_m": round(float(d.xpos[base][0]), 3), "y_m": round(float(d.xpos[base][1]), 3),
            "heading_drift_rad": round(math.atan2(rot[1, 0], rot[0, 0]), 3), "fell_at_s": fell}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("robot", choices=["h1", "gr1_t2"])
    ap.add_argument("policy", help="TorchScript file of the vendor's walker")
    ap.add_argument("--model", help="MJCF of the emulated robot (default: the bundled model)")
    ap.add_argument("--vx", type=float, nargs="+", default=[0.0])
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    for vx in a.vx:
        print(json.dumps(run(a.robot, a.policy, a.model or str(bundled_model(a.robot)), vx, a.duration)), flush=True)


if __name__ == "__main__":
    main()

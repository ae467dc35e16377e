"""Synthetic policies of the forms other trainers export (never the real files: tests build their own)."""
from __future__ import annotations

import warnings
from pathlib import Path

import torch


class UnitreeFormLSTM(torch.nn.Module):
    """unitree_rl_gym's exported LSTM policy, in form: `memory` LSTM, `actor` MLP, the state in two
    buffers that every forward overwrites, and reset_memory()."""

    def __init__(self, n_obs: int = 41, n_actions: int = 10, hidden: int = 64):
        super().__init__()
        self.memory = torch.nn.LSTM(n_obs, hidden, 1)
        self.actor = torch.nn.Sequential(torch.nn.Linear(hidden, 32), torch.nn.ELU(), torch.nn.Linear(32, n_actions))
        self.register_buffer("hidden_state", torch.zeros(1, 1, hidden))
        self.register_buffer("cell_state", torch.zeros(1, 1, hidden))

    def forward(self, x):
        out, (h, c) = self.memory(x.unsqueeze(0), (self.hidden_state, self.cell_state))
        self.hidden_state[:] = h
        self.cell_state[:] = c
        return self.actor(out.squeeze(0))

    @torch.jit.export
    def reset_memory(self):
        self.hidden_state[:] = 0.0
        self.cell_state[:] = 0.0


class FourierFormMLP(torch.nn.Module):
    """Fourier's GR-1 walker, in form: an actor-critic whose forward is the actor's mean."""

    def __init__(self, n_obs: int = 39, n_actions: int = 10):
        super().__init__()
        self.actor = torch.nn.Sequential(torch.nn.Linear(n_obs, 64), torch.nn.ELU(), torch.nn.Linear(64, n_actions))
        self.critic = torch.nn.Sequential(torch.nn.Linear(n_obs + 5, 16), torch.nn.ELU(), torch.nn.Linear(16, 1))
        self.std = torch.nn.Parameter(torch.ones(n_actions))

    def forward(self, observations):
        return self.actor(observations.detach())


def scripted(module: torch.nn.Module, path: Path, seed: int = 0, action_gain: float = 1.0) -> Path:
    """Random weights large enough that the state and the clip matter; `action_gain` scales the
    output layer (small: a policy the emulated robot can stand under)."""
    torch.manual_seed(seed)
    for p in module.parameters():
        torch.nn.init.normal_(p, 0.0, 0.3)
    with torch.no_grad():
        for p in module.actor[-1].parameters():
            p.mul_(action_gain)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.save's: the form is the point
        torch.jit.save(torch.jit.script(module.eval()), str(path))
    return path


DEPLOY_COMMON = """
kps: [150, 150, 150, 200, 40,  150, 150, 150, 200, 40]
kds: [2, 2, 2, 4, 2,  2, 2, 2, 4, 2]
default_angles: [0, 0.0, -0.1, 0.3, -0.2, 0, 0.0, -0.1, 0.3, -0.2]
ang_vel_scale: 0.25
dof_pos_scale: 1.0
dof_vel_scale: 0.05
action_scale: 0.25
cmd_scale: [2.0, 2.0, 0.25]
num_actions: 10
num_obs: 41
"""
# deploy_real's form: H1's motor slots (unitree_rl_gym's deploy/deploy_real/configs/h1.yaml layout)
DEPLOY_REAL = DEPLOY_COMMON + """
control_dt: 0.02
msg_type: "go"
imu_type: "torso"
leg_joint2motor_idx: [7, 3, 4, 5, 10, 8, 0, 1, 2, 11]
arm_waist_joint2motor_idx: [6, 16, 17, 18, 19, 12, 13, 14, 15]
arm_waist_kps: [300, 100, 100, 50, 50, 100, 100, 50, 50]
arm_waist_kds: [3, 2, 2, 2, 2, 2, 2, 2, 2]
arm_waist_target: [0, 0, 0.1, 0, 0, 0, 0, 0, 0]
max_cmd: [0.8, 0.5, 1.57]
"""
DEPLOY_MUJOCO = DEPLOY_COMMON + """
policy_path: "{LEGGED_GYM_ROOT_DIR}/deploy/pre_train/h1/motion.pt"
simulation_duration: 60.0
simulation_dt: 0.002
control_decimation: 10
cmd_init: [0.5, 0, 0]
"""

# Fourier's GR-1 walker's facts in a policy description (docs/policies.md), for FourierFormMLP
FOURIER_DESCRIPTION = """
robot: gr1
joints: [l_hip_roll, l_hip_yaw, l_hip_pitch, l_knee_pitch, l_ankle_pitch,
         r_hip_roll, r_hip_yaw, r_hip_pitch, r_knee_pitch, r_ankle_pitch]
default_pose: [0.0, 0.0, -0.2618, 0.5236, -0.2618, 0.0, 0.0, -0.2618, 0.5236, -0.2618]
kp: [57.0, 43.0, 114.0, 114.0, 15.3, 57.0, 43.0, 114.0, 114.0, 15.3]
kd: [5.7, 4.3, 11.4, 11.4, 1.53, 5.7, 4.3, 11.4, 11.4, 1.53]
observation:
  terms: [{name: base_ang_vel}, {name: projected_gravity}, {name: commands}, {name: joint_pos}, {name: joint_vel},
          {name: last_action}]
  clip: 100.0
action:
  scale: [1.0]
  clip: 100.0
  lower: [-0.44, -1.05, -2.1, -0.44, -1.4, -1.14, -1.05, -2.1, -0.44, -1.4]
  upper: [1.14, 1.05, 1.05, 2.27, 0.87, 0.44, 1.05, 1.05, 2.27, 0.87]
hold:
  l_ankle_roll: {target: 0.0, kp: 100.0, kd: 3.0}
  r_ankle_roll: {target: 0.0, kp: 100.0, kd: 3.0}
decimation: 20
"""


def unitree_teacher(folder: Path, seed: int = 0, action_gain: float = 0.3) -> Path:
    """A synthetic unitree_rl_gym H1 walker (LSTM, held arms, gait clock) exported by pimd-export: the
    teacher the distillation tests use. A small `action_gain`: the emulated robot stays up under it."""
    from pimd.export.cli import main

    folder.mkdir(parents=True, exist_ok=True)
    pt = scripted(UnitreeFormLSTM(), folder / "motion.pt", seed=seed, action_gain=action_gain)
    (folder / "deploy_real.yaml").write_text(DEPLOY_REAL)
    assert main([str(pt), "--from", "unitree-rl-gym", "--deploy-config", str(folder / "deploy_real.yaml"),
                 "--robot", "h1", "-o", str(folder / "teacher"), "--check", "1"]) == 0
    return folder / "teacher.onnx"


def fourier_teacher(folder: Path, seed: int = 0, action_gain: float = 0.3) -> Path:
    """A synthetic Fourier GR-1 walker (feed-forward, per-joint action bounds, held ankle rolls and the config's
    rest) exported by pimd-export."""
    from pimd.export.cli import main

    folder.mkdir(parents=True, exist_ok=True)
    pt = scripted(FourierFormMLP(), folder / "walk.pt", seed=seed, action_gain=action_gain)
    (folder / "walk.yaml").write_text(FOURIER_DESCRIPTION)
    assert main([str(pt), "--from", "torchscript", "--describe", str(folder / "walk.yaml"), "--robot", "gr1",
                 "-o", str(folder / "teacher"), "--check", "1"]) == 0
    return folder / "teacher.onnx"

"""The emulated GR-1 on its closed-chain ankle model (config/models/gr1_t{1,2}_closed.xml).

There the ankle motors (cranks) are the actuated joints and ankle pitch/roll are passive, so the
emulator's commands and state are in motor space at the ankle slots, exactly like the robot's
hardware order: l_ankle_pitch/l_ankle_roll (hardware index 4/5) become l_ankle_upper_motor/
l_ankle_lower_motor, and likewise on the right (10/11).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pimd.drivers.emulator import Emulator, EmulatorConfig
from pimd.drivers.gr1.ankle import AnkleGeometry, AnklePair
from pimd.errors import ConfigError
from pimd.robot_config import RobotConfig
from pimd.terrain import Terrain

# hardware ankle slot (joint-space name) -> the motor that sits in it
ANKLE_MOTORS = {
    "l_ankle_pitch": "l_ankle_upper_motor", "l_ankle_roll": "l_ankle_lower_motor",
    "r_ankle_pitch": "r_ankle_upper_motor", "r_ankle_roll": "r_ankle_lower_motor",
}
ANKLE_JOINTS = ("l_ankle_pitch", "l_ankle_roll", "r_ankle_pitch", "r_ankle_roll")  # AnklePair rows (l, r)


def closed_model_path(robot: RobotConfig) -> Path:
    """The variant's serial model file with `_closed` before the suffix (gr1_t1.xml -> gr1_t1_closed.xml)."""
    p = robot.model_path
    return p.with_name(f"{p.stem}_closed{p.suffix}")


def motor_joint_names(robot: RobotConfig) -> tuple[str, ...]:
    """Hardware order, ankle slots in motor space."""
    return tuple(ANKLE_MOTORS.get(j, j) for j in robot.joint_names)


def ankle_pose(values: dict[str, float]) -> np.ndarray:
    """(2, 2) rows (left, right), columns (pitch, roll) from joint-space values by name."""
    return np.array([values[j] for j in ANKLE_JOINTS]).reshape(2, 2)


def motor_positions(pair: AnklePair, pose: np.ndarray) -> dict[str, float]:
    """Motor angles by name for a (2, 2) ankle pose (clamped into the workspace by the mapping)."""
    motors = pair.inverse(pose).motors.ravel()
    return {ANKLE_MOTORS[j]: float(q) for j, q in zip(ANKLE_JOINTS, motors)}


def closed_chain_emulator(robot: RobotConfig, terrain: Terrain, cfg: EmulatorConfig | None = None,
                          pair: AnklePair | None = None) -> Emulator:
    """Emulator on the closed-chain model: actuated = motor_joint_names(robot), hoist target =
    the default pose with the ankles mapped to motor angles by AnklePair.inverse."""
    if robot.robot != "gr1" or robot.variant is None:
        raise ConfigError(f"{robot.source}: the closed-chain ankle model is for GR-1 with a variant (T1, T2)")
    pair = pair or AnklePair(AnkleGeometry.for_variant(robot.variant))
    default = motor_positions(pair, ankle_pose(robot.default_pose))
    return Emulator(robot, terrain, cfg, model_path=closed_model_path(robot), actuated=motor_joint_names(robot),
                    default_q=default)

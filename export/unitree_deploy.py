"""unitree_rl_gym's deploy yaml -> a policy description.

Two forms: deploy_real (`leg_joint2motor_idx` and the held `arm_waist_*` joints by motor index,
read through the robot config's hardware order, which is H1's LowCmd motor table) and
deploy_mujoco (no indices: the actions follow their legs-only MJCF's joint order, and the other
joints are held with the robot config's stand gains). The observation is the one Unitree's
deploy scripts build; the gait period (0.8 s) is written in those scripts, not in the yaml."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from pimd.errors import ContractError
from pimd.export.description import ActionSpec, HoldSpec, ObservationSpec, PolicyDescription, TermSpec
from pimd.input_files import read_text
from pimd.robot_config import RobotConfig
from pimd.typed_config import from_dict, parse_yaml

GAIT_PERIOD_S = 0.8
# unitree_rl_gym's resources/robots/h1/h1.xml: the actuated joints in order (deploy_mujoco's action order)
H1_MJCF_ORDER = ("left_hip_yaw_joint", "left_hip_roll_joint", "left_hip_pitch_joint", "left_knee_joint",
                 "left_ankle_joint", "right_hip_yaw_joint", "right_hip_roll_joint", "right_hip_pitch_joint",
                 "right_knee_joint", "right_ankle_joint")
MJCF_ORDERS = {"h1": H1_MJCF_ORDER}


@dataclass(frozen=True)
class DeployYaml:
    """The keys both forms share, and deploy_real's own (None in deploy_mujoco)."""

    kps: tuple[float, ...]
    kds: tuple[float, ...]
    default_angles: tuple[float, ...]
    ang_vel_scale: float
    dof_pos_scale: float
    dof_vel_scale: float
    action_scale: float
    cmd_scale: tuple[float, float, float]
    num_actions: int
    num_obs: int
    leg_joint2motor_idx: tuple[int, ...] | None = None
    arm_waist_joint2motor_idx: tuple[int, ...] | None = None
    arm_waist_kps: tuple[float, ...] | None = None
    arm_waist_kds: tuple[float, ...] | None = None
    arm_waist_target: tuple[float, ...] | None = None
    control_dt: float | None = None  # deploy_real
    simulation_dt: float | None = None  # deploy_mujoco: control_dt = simulation_dt * control_decimation
    control_decimation: int | None = None
    # read by Unitree's scripts, not by the policy: accepted and left alone
    msg_type: str | None = None
    imu_type: str | None = None
    weak_motor: tuple[int, ...] | None = None
    lowcmd_topic: str | None = None
    lowstate_topic: str | None = None
    policy_path: str | None = None
    xml_path: str | None = None
    simulation_duration: float | None = None
    cmd_init: tuple[float, ...] | None = None
    max_cmd: tuple[float, ...] | None = None


def _motor_joints(robot: RobotConfig, idx: tuple[int, ...], field: str, where: str) -> tuple[str, ...]:
    hw = robot.hardware_joints  # the motor table: slot i's joint (None: an unused slot)
    names = []
    for i in idx:
        if not 0 <= i < len(hw) or hw[i] is None:
            raise ContractError(f"{where}: field '{field}': motor index {i} is not a joint of {robot.robot} "
                                f"(its motor table has {len(hw)} slots)")
        names.append(hw[i])
    return tuple(names)


def read_deploy_yaml(path: str | Path, robot: RobotConfig, gait_period: float = GAIT_PERIOD_S) -> PolicyDescription:
    where = str(path)
    y = from_dict(DeployYaml, parse_yaml(read_text(path, "deploy config"), where), where)
    n = y.num_actions
    for name in ("kps", "kds", "default_angles"):
        if len(getattr(y, name)) != n:
            raise ContractError(f"{where}: field '{name}' has {len(getattr(y, name))} values, num_actions is {n}")
    want_obs = 3 + 3 + 3 + 3 * n + 2
    if y.num_obs != want_obs:
        raise ContractError(f"{where}: field 'num_obs': {y.num_obs}, but Unitree's observation for {n} actions has "
                            f"{want_obs} (ang vel 3, gravity 3, command 3, q/dq/action {n} each, gait clock 2)")
    decimation = PolicyDescription.decimation
    if y.leg_joint2motor_idx is not None:  # deploy_real
        if len(y.leg_joint2motor_idx) != n:
            raise ContractError(f"{where}: field 'leg_joint2motor_idx' has {len(y.leg_joint2motor_idx)} motors, "
                                f"num_actions is {n}")
        joints = _motor_joints(robot, y.leg_joint2motor_idx, "leg_joint2motor_idx", where)
        held = _held(y, robot, where)
        dt = y.control_dt
    else:  # deploy_mujoco
        order = MJCF_ORDERS.get(robot.robot)
        if order is None or len(order) != n:
            raise ContractError(f"{where}: a deploy_mujoco yaml (no leg_joint2motor_idx) names no joints; pimd knows "
                                f"their MJCF's order for {', '.join(MJCF_ORDERS)} ({len(H1_MJCF_ORDER)} actions)")
        joints, held = order, {}
        dt = y.simulation_dt * y.control_decimation if y.simulation_dt and y.control_decimation else None
        if y.control_decimation:  # their sim2sim's split, which pimd's emulator then uses too
            decimation = y.control_decimation
    if dt is not None and not math.isclose(dt, 0.02, rel_tol=1e-6):
        raise ContractError(f"{where}: the policy period is {dt:g} s; pimd's loop runs at 0.02 s")
    if len(set(joints)) != n:
        raise ContractError(f"{where}: field 'leg_joint2motor_idx' names a motor twice: {list(y.leg_joint2motor_idx)}")
    terms = (TermSpec("base_ang_vel", (y.ang_vel_scale,)), TermSpec("projected_gravity"),
             TermSpec("commands", y.cmd_scale), TermSpec("joint_pos", (y.dof_pos_scale,)),
             TermSpec("joint_vel", (y.dof_vel_scale,)), TermSpec("last_action"), TermSpec("gait_clock"))
    return PolicyDescription(joints=joints, default_pose=y.default_angles, kp=y.kps, kd=y.kds,
                             observation=ObservationSpec(terms=terms, clip=math.inf, history=1),
                             action=ActionSpec(scale=(y.action_scale,), clip=math.inf),
                             hold=held, gait_period=gait_period, decimation=decimation, robot=robot.robot)


def _held(y: DeployYaml, robot: RobotConfig, where: str) -> dict[str, HoldSpec]:
    if y.arm_waist_joint2motor_idx is None:
        return {}
    idx = y.arm_waist_joint2motor_idx
    for name in ("arm_waist_kps", "arm_waist_kds", "arm_waist_target"):
        v = getattr(y, name)
        if v is None or len(v) != len(idx):
            raise ContractError(f"{where}: field '{name}' has {'no' if v is None else len(v)} values for "
                                f"{len(idx)} arm_waist_joint2motor_idx motors")
    joints = _motor_joints(robot, idx, "arm_waist_joint2motor_idx", where)
    return {j: HoldSpec(t, kp, kd) for j, t, kp, kd in zip(joints, y.arm_waist_target, y.arm_waist_kps,
                                                           y.arm_waist_kds)}

"""The training model: the robot's MJCF, the floor and terrain tiles, PD position actuators and
the sensors the rewards read.

The motors become PD actuators (gain kp, bias [0, -kp, -kd], force clamped at the effort limit),
so MuJoCo applies the emulator's law tau = clip(kp (q* - q) - kd dq, +-effort) at every physics
step while ctrl holds the targets q*. The integrator is Euler: joint damping implicit, the PD
terms explicit, as in the emulator (implicitfast there, with torque motors: the same split)."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pimd.contract import PolicyContract
from pimd.drivers.mujoco_world import TERRAIN_FRICTION, TERRAIN_GROUP, TERRAIN_PREFIX, add_terrain, load_spec
from pimd.errors import ConfigError
from pimd.kinematics import foot_envelope
from pimd.robot_config import RobotConfig
from pimd.terrain import make_terrain
from pimd.train.tiles import TerrainWorld

FOOT_POINTS = ("front", "middle", "hind", "left", "right")
_STATE = mujoco.mjtState


@dataclass
class SensorLayout:
    """Column slices of one physics step's sensordata."""

    torque: slice  # actuator forces, actuator order
    foot_points: slice  # feet x FOOT_POINTS x 3, world frame
    foot_vel: slice  # feet x 3, world frame, sole middle
    contact: slice  # feet x 3: net contact force the foot exerts (the force on it is minus this)
    size: int


@dataclass
class TrainWorld:
    model: mujoco.MjModel
    robot: RobotConfig
    contract: PolicyContract
    terrain: TerrainWorld
    joint_names: tuple[str, ...]  # actuated joints, in the model's actuator order
    policy_act: np.ndarray  # actuator index of each policy joint
    qpos_adr: np.ndarray  # qpos index of each actuator's joint
    dof_adr: np.ndarray
    kp: np.ndarray  # per actuator (policy gains for policy joints, stand gains for held ones)
    kd: np.ndarray
    effort: np.ndarray
    default_q: np.ndarray  # per actuator
    base_body: int
    foot_bodies: np.ndarray
    robot_geoms: np.ndarray
    terrain_geoms: np.ndarray
    sensors: SensorLayout
    spawn_z: float  # root height of the settled stance on flat ground
    qpos0: np.ndarray  # settled stance at the origin (see settled_stance)

    @property
    def n_policy(self) -> int:
        return len(self.policy_act)

    def state_slices(self) -> tuple[slice, slice]:
        """qpos and qvel inside a mjSTATE_FULLPHYSICS vector."""
        m = self.model
        t = mujoco.mj_stateSize(m, _STATE.mjSTATE_TIME)
        nq, nv = mujoco.mj_stateSize(m, _STATE.mjSTATE_QPOS), mujoco.mj_stateSize(m, _STATE.mjSTATE_QVEL)
        return slice(t, t + nq), slice(t + nq, t + nq + nv)


def _add_foot_sensors(spec: mujoco.MjSpec, feet: tuple[str, ...]) -> None:
    """Five points on each sole (front, middle, hind, left, right) at the bottom of the foot's collision
    geoms' envelope: any foot shape (a box, a vendor's capsules or mesh)."""
    try:
        model = spec.compile()
    except ValueError as e:
        raise ConfigError(f"cannot compile the robot model: {e}") from None
    for f in feet:
        x0, x1, y0, y1, bottom = foot_envelope(model, f, "model")
        px, py, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2
        offsets = {"front": (hx, 0), "middle": (0, 0), "hind": (-hx, 0), "left": (0, hy), "right": (0, -hy)}
        body = spec.body(f)
        for name in FOOT_POINTS:
            dx, dy = offsets[name]
            body.add_site(name=f"{f}_{name}", pos=[px + dx, py + dy, bottom])
    for f in feet:
        for name in FOOT_POINTS:
            spec.add_sensor(name=f"{f}_{name}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{f}_{name}")
    for f in feet:
        spec.add_sensor(name=f"{f}_vel", type=mujoco.mjtSensor.mjSENS_FRAMELINVEL,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{f}_middle")
    for f in feet:
        s = spec.add_sensor(name=f"{f}_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                            objtype=mujoco.mjtObj.mjOBJ_BODY, objname=f)
        s.intprm[0], s.intprm[1], s.intprm[2] = 2, 3, 1  # data: force; reduce: net force; one slot


_STANCES: dict[tuple, dict] = {}  # per process: the stance is simulated once per robot config


def settled_stance(robot: RobotConfig, hold_s: float = 1.0) -> dict[str, np.ndarray | float]:
    """Joint angles and root pose of the robot standing in its default pose on flat ground after
    the emulator's hoist has lowered it and let go (what the daemon walks from). Starting
    episodes here, not from the unloaded pose dropped onto the floor, keeps the weakly sprung
    ankles (GR-1 kp 11) in the stance's basin of balance."""
    from pimd.drivers.base import JointCommand
    from pimd.drivers.emulator import Emulator, EmulatorConfig

    key = (robot.source, robot.variant, robot.model.file, hold_s)
    if key in _STANCES:
        return _STANCES[key]

    emu = Emulator(robot, make_terrain("flat"), EmulatorConfig(joint_pos_noise=0.0, joint_vel_noise=0.0))
    names = robot.joint_names
    cmd = JointCommand(q=np.array([robot.default_pose[j] for j in names]), dq=np.zeros(len(names)),
                       kp=np.array([robot.stand.kp[j] for j in names]), kd=np.array([robot.stand.kd[j] for j in names]),
                       tau_ff=np.zeros(len(names)))
    emu.apply(cmd)
    released, ticks = None, 0
    while ticks < 1000 and (released is None or ticks < released + hold_s / 0.02):
        emu.step_tick()
        ticks += 1
        if released is None and not emu.hoist.attached:
            released = ticks
    if released is None:
        raise ConfigError(f"{robot.source}: the emulator's hoist never let the robot go: no settled stance")
    m, d = emu.model, emu.data
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.model.base_body)
    jroot = m.body_jntadr[root]
    out: dict[str, np.ndarray | float] = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, jroot):
                                          np.concatenate([[0.0, 0.0], d.qpos[2:3], d.qpos[3:7]])}
    for j in names:
        out[j] = float(d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]])
    _STANCES[key] = out
    return out


def build_train_world(robot: RobotConfig, terrain: TerrainWorld, contract: PolicyContract | None = None,
                      timestep: float = 0.002) -> TrainWorld:
    contract = contract or PolicyContract.for_robot(robot, "pim")
    spec = load_spec(robot.model_path)
    add_terrain(spec, make_terrain("flat"))
    for i, b in enumerate(terrain.boxes):
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, b.rotation().ravel())
        spec.worldbody.add_geom(name=f"{TERRAIN_PREFIX}_tile_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(b.center),
                                quat=list(q), size=list(b.half), group=TERRAIN_GROUP,
                                friction=[TERRAIN_FRICTION, 0.005, 0.0001], contype=1, conaffinity=1,
                                rgba=[0.6, 0.55, 0.45, 1])
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    names = robot.joint_names
    stand_kp, stand_kd = robot.stand.kp, robot.stand.kd
    pol_kp = dict(zip(contract.joint_names, contract.kp))
    pol_kd = dict(zip(contract.joint_names, contract.kd))
    by_joint = {a.target: a for a in spec.actuators}
    for j in names:
        a = by_joint.get(j)
        if a is None:
            raise ConfigError(f"{robot.model_path}: no actuator drives joint '{j}'")
        kp, kd, eff = pol_kp.get(j, stand_kp[j]), pol_kd.get(j, stand_kd[j]), robot.limits[j].effort
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[0] = kp
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[0], a.biasprm[1], a.biasprm[2] = 0.0, -kp, -kd
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-eff, eff]
    # in the model's actuator order, which SensorLayout.torque promises (the config's joint order is another:
    # H1's differs)
    for a in spec.actuators:
        spec.add_sensor(name=f"{a.target}_torque", type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
                        objtype=mujoco.mjtObj.mjOBJ_ACTUATOR, objname=a.name)
    _add_foot_sensors(spec, robot.model.foot_bodies)
    try:
        m = spec.compile()
    except ValueError as e:
        raise ConfigError(f"{robot.model_path}: cannot compile the training world: {e}") from None
    return _layout(m, robot, contract, terrain)


def _layout(m: mujoco.MjModel, robot: RobotConfig, contract: PolicyContract, terrain: TerrainWorld) -> TrainWorld:
    act_of = {}
    for i in range(m.nu):
        act_of[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[i, 0])] = i
    missing = sorted(set(robot.joint_names) - set(act_of))
    if missing or m.nu != len(robot.joint_names):
        raise ConfigError(f"{robot.model_path}: actuated joints differ from the config's ({missing[:3] or 'extra actuators'})")
    names = tuple(act_of)
    jid = m.actuator_trnid[:, 0]
    policy_act = np.array([act_of[j] for j in contract.joint_names])
    nf, nu = len(robot.model.foot_bodies), m.nu
    sensors = SensorLayout(torque=slice(0, nu), foot_points=slice(nu, nu + 15 * nf),
                           foot_vel=slice(nu + 15 * nf, nu + 18 * nf), contact=slice(nu + 18 * nf, nu + 21 * nf),
                           size=nu + 21 * nf)
    if m.nsensordata != sensors.size:
        raise ConfigError(f"{robot.model_path}: the model has its own sensors ({m.nsensordata - sensors.size} values); "
                          f"the trainer expects none")
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.model.base_body)
    feet = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f) for f in robot.model.foot_bodies])
    geom_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
    terrain_geoms = np.array([g for g, n in enumerate(geom_names) if n.startswith(TERRAIN_PREFIX + "_")])
    robot_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] != 0])
    qpos0 = m.qpos0.copy()
    for name, value in settled_stance(robot).items():
        adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]
        qpos0[adr:adr + np.size(value)] = value
    z = float(qpos0[2])
    return TrainWorld(
        model=m, robot=robot, contract=contract, terrain=terrain, joint_names=names, policy_act=policy_act,
        qpos_adr=m.jnt_qposadr[jid].copy(), dof_adr=m.jnt_dofadr[jid].copy(),
        kp=m.actuator_gainprm[:, 0].copy(), kd=-m.actuator_biasprm[:, 2].copy(),
        effort=m.actuator_forcerange[:, 1].copy(), default_q=np.array([robot.default_pose[j] for j in names]),
        base_body=base, foot_bodies=feet, robot_geoms=robot_geoms, terrain_geoms=terrain_geoms,
        sensors=sensors, spawn_z=z, qpos0=qpos0)

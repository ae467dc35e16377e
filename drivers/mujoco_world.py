"""Join a robot model (MJCF) and a terrain into one MuJoCo model, and place the robot.

Terrain geoms are named "terrain_*" and sit in geom group TERRAIN_GROUP, so ray casts
(height scans, LiDAR) can see the terrain alone: pass a geomgroup mask with only that
group set. Robot geoms use group 1 and collide with the terrain, not with each other.

Placing the robot: `data.qpos[:] = spawn_qpos(model, terrain, "pelvis", default_pose)`
then `mujoco.mj_forward(model, data)`: the free root joint is put at (x, y) with the
requested yaw and at the height where the lowest robot geom touches the terrain, the
other joints at the given pose (unnamed joints keep the model's reference pose).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import mujoco
import numpy as np

from pimd.errors import ConfigError
from pimd.terrain import Terrain

TERRAIN_PREFIX = "terrain"
TERRAIN_GROUP = 2
TERRAIN_FRICTION = 1.0
_BOX, _CYLINDER, _CAPSULE, _SPHERE = (
    int(t) for t in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER,
                     mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE)
)


def bundled_model(name: str) -> Path:
    """Path of a model shipped in pimd.configs/models ("h1", "gr1_t1", "gr1_t2")."""
    import pimd.configs

    path = Path(pimd.configs.__file__).resolve().parent / "models" / f"{name}.xml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.xml"))
        raise ConfigError(f"unknown robot model '{name}' (known: {', '.join(known)})")
    return path


def load_spec(model_path: str | Path) -> mujoco.MjSpec:
    path = Path(model_path)
    if not path.is_file():
        raise ConfigError(f"{path}: robot model file not found")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as e:
        raise ConfigError(f"{path}: cannot parse robot model: {str(e).splitlines()[0]}") from None


def add_terrain(spec: mujoco.MjSpec, terrain: Terrain) -> None:
    """Floor plane (infinite) plus one static box geom per terrain box, on the worldbody."""
    world = spec.worldbody
    common = dict(group=TERRAIN_GROUP, friction=[TERRAIN_FRICTION, 0.005, 0.0001], contype=1, conaffinity=1)
    world.add_geom(name=f"{TERRAIN_PREFIX}_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                   rgba=[0.45, 0.5, 0.55, 1], **common)
    for i, b in enumerate(terrain.boxes):
        world.add_geom(name=f"{TERRAIN_PREFIX}_{terrain.name}_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                       pos=list(b.center), quat=list(b.quat()), size=list(b.half_size),
                       rgba=[0.6, 0.55, 0.45, 1], **common)


def build_world(model_path: str | Path, terrain: Terrain, timestep: float = 0.002) -> mujoco.MjModel:
    spec = load_spec(model_path)
    add_terrain(spec, terrain)
    spec.option.timestep = timestep
    try:
        return spec.compile()
    except ValueError as e:
        raise ConfigError(f"{model_path}: cannot compile model with terrain '{terrain.name}': {e}") from None


def qpos_addresses(model: mujoco.MjModel, names, where: str) -> np.ndarray:
    """qpos address of each named joint; a joint the model lacks is a ConfigError: '<where> has no joint ...'."""
    adr = []
    for name in names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise ConfigError(f"{where} has no joint '{name}'")
        adr.append(model.jnt_qposadr[jid])
    return np.array(adr, dtype=np.intp)


def _root_qpos_adr(model: mujoco.MjModel, base_body: str) -> int:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, base_body)
    if bid < 0:
        raise ConfigError(f"model has no body '{base_body}'")
    jid = model.body_jntadr[bid]
    if model.body_jntnum[bid] < 1 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_FREE:
        raise ConfigError(f"body '{base_body}' has no free joint")
    return int(model.jnt_qposadr[jid])


def _posed_qpos(model: mujoco.MjModel, base_body: str, joint_pose: Mapping[str, float],
                xy: tuple[float, float], yaw: float) -> np.ndarray:
    qpos = model.qpos0.copy()
    adr = _root_qpos_adr(model, base_body)
    qpos[adr:adr + 7] = (xy[0], xy[1], 0.0, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    qpos[qpos_addresses(model, joint_pose, "pose: model")] = list(joint_pose.values())
    return qpos


def _lowest_points(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Candidate lowest points (k, 3) of every robot geom: box corners (also for cylinders,
    a conservative bound), capsule ends and sphere centres lowered by the radius."""
    pts = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        c, r, s = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        t = int(model.geom_type[g])  # plain int: numpy ints do not match the enum in `in`
        if t in (_BOX, _CYLINDER):
            half = (s[0], s[1], s[2]) if t == _BOX else (s[0], s[0], s[1])
            signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
            pts.extend(c + (signs * half) @ r.T)
        elif t == _CAPSULE:
            axis = r[:, 2] * s[1]
            pts.extend([c + axis - (0, 0, s[0]), c - axis - (0, 0, s[0])])
        elif t == _SPHERE:
            pts.append(c - (0, 0, s[0]))
    return np.array(pts)


def spawn_height(model: mujoco.MjModel, terrain: Terrain, base_body: str, joint_pose: Mapping[str, float],
                 xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0, clearance: float = 0.001) -> float:
    """Root z at which the robot, in `joint_pose`, clears the terrain by `clearance` m."""
    data = mujoco.MjData(model)
    data.qpos[:] = _posed_qpos(model, base_body, joint_pose, xy, yaw)
    mujoco.mj_kinematics(model, data)
    pts = _lowest_points(model, data)
    return float(clearance - np.min(pts[:, 2] - terrain.height(pts[:, 0], pts[:, 1])))


def spawn_qpos(model: mujoco.MjModel, terrain: Terrain, base_body: str, joint_pose: Mapping[str, float],
               xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0, clearance: float = 0.001) -> np.ndarray:
    """Full qpos: root at (x, y, spawn_height) with `yaw`, joints at `joint_pose`."""
    qpos = _posed_qpos(model, base_body, joint_pose, xy, yaw)
    qpos[_root_qpos_adr(model, base_body) + 2] = spawn_height(model, terrain, base_body, joint_pose, xy, yaw, clearance)
    return qpos

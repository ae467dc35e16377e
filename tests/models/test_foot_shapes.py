"""The daemon's base-height kinematics and the trainer's sole points on any foot shape: H1 with
its box soles swapped for a mesh of the same box, for capsules, for spheres, for cylinders."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pimd.drivers.mujoco_world import bundled_model
from pimd.errors import ConfigError
from pimd.kinematics import BaseHeight, foot_envelope
from pimd.robot_config import load_robot_config

H1 = load_robot_config("h1")
SOLE_HALF, SOLE_POS = (0.15, 0.04, 0.01), (0.05, 0.0, -0.06)  # drivers/models/h1.py


def h1_with_feet(path: Path, add) -> Path:
    """Our H1, each foot's collision geoms (the sole box, the ankle capsule) replaced by add(spec, body)."""
    spec = mujoco.MjSpec.from_file(str(bundled_model("h1")))
    for side in ("left", "right"):
        body = spec.body(f"{side}_ankle_link")
        for g in list(body.geoms):
            spec.delete(g)
        add(spec, body)
    path.write_text(spec.to_xml())
    return path


def config_for(model: Path):
    return dataclasses.replace(H1, model=dataclasses.replace(H1.model, file=str(model)))


def random_states(n: int, joints: int, seed: int = 5):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        quat = rng.normal(size=4)
        yield rng.uniform(-0.4, 0.4, joints), quat / np.linalg.norm(quat)


def box_only(spec, body) -> None:
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(SOLE_HALF), pos=list(SOLE_POS))


def box_mesh(spec, body) -> None:
    name = f"{body.name}_sole_mesh"
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * SOLE_HALF + SOLE_POS
    spec.add_mesh(name=name, uservert=corners.reshape(-1).tolist())
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name)


def test_a_mesh_sole_reads_as_the_box_it_is(tmp_path: Path) -> None:
    box = BaseHeight(config_for(h1_with_feet(tmp_path / "box.xml", box_only)), H1.joint_names)
    mesh = BaseHeight(config_for(h1_with_feet(tmp_path / "mesh.xml", box_mesh)), H1.joint_names)
    for q, quat in random_states(20, len(H1.joint_names)):
        assert mesh(q, quat) == pytest.approx(box(q, quat), abs=1e-6)  # MuJoCo keeps mesh vertices in float32
    m = mujoco.MjModel.from_xml_path(str(tmp_path / "mesh.xml"))
    assert foot_envelope(m, "left_ankle_link", "mesh") == pytest.approx((-0.10, 0.20, -0.04, 0.04, -0.07))


@pytest.mark.parametrize("shape", ["capsule", "sphere", "cylinder"])
def test_round_feet_against_their_lowest_point(shape: str, tmp_path: Path) -> None:
    """Lowest point of a capsule: its axis ends lowered by r; of a sphere: its centre lowered by r;
    of a cylinder (axis along x): its ends' rims, exact to RIM_POINTS' 0.5 % of r."""
    r, half = 0.03, 0.12

    def add(spec, body) -> None:
        kind = getattr(mujoco.mjtGeom, f"mjGEOM_{shape.upper()}")
        if shape == "sphere":
            for x in (-0.05, 0.15):
                body.add_geom(type=kind, size=[r, 0, 0], pos=[x, 0, -0.07 + r])
        else:
            body.add_geom(type=kind, size=[r, half, 0], pos=[0.05, 0, -0.07 + r], quat=[0.7071068, 0, 0.7071068, 0])

    path = h1_with_feet(tmp_path / f"{shape}.xml", add)
    bh = BaseHeight(config_for(path), H1.joint_names)
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    feet = [g for g in range(m.ngeom) if m.geom_bodyid[g] in {m.body(f).id for f in H1.model.foot_bodies}]
    adr = [m.joint(j).qposadr[0] for j in H1.joint_names]
    for q, quat in random_states(20, len(H1.joint_names)):
        d.qpos[3:7], d.qpos[adr] = quat, q
        mujoco.mj_kinematics(m, d)
        lows = []
        for g in feet:
            c, axis = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2]
            if shape == "sphere":
                lows.append(c[2] - r)
            elif shape == "capsule":
                lows.append(c[2] - abs(axis[2]) * half - r)
            else:
                lows.append(c[2] - abs(axis[2]) * half - r * np.sqrt(max(0.0, 1 - axis[2] ** 2)))
        assert bh(q, quat) == pytest.approx(d.qpos[2] - min(lows), abs=0.005 * r if shape == "cylinder" else 1e-9)
    assert foot_envelope(m, "right_ankle_link", shape)[4] == pytest.approx(-0.07)


def test_an_unsupported_foot_shape_is_one_line(tmp_path: Path) -> None:
    def add(spec, body) -> None:
        body.add_geom(name=f"{body.name}_egg", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[0.1, 0.04, 0.01],
                      pos=list(SOLE_POS))

    with pytest.raises(ConfigError, match=r"foot geom 'left_ankle_link_egg': type ellipsoid is not a foot shape"):
        BaseHeight(config_for(h1_with_feet(tmp_path / "egg.xml", add)), H1.joint_names)

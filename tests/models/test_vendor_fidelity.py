"""The models against the vendors' own figures: every link's mass, centre of mass and inertia
tensor within 1 %, every joint frame and axis (forward kinematics at random poses), the
total mass, the feet's contact envelope, the standing base height at the default pose, and the
robot configs' limits, efforts and velocities equal to the models' joints.

GR-1's reference is Fourier's URDF itself, from the fourier-robot-descriptions package (test
extra), loaded by Pinocchio; H1's is Unitree's table transcribed in pimd.drivers.models.h1_figures
(no package ships it), written out as a URDF and loaded by Pinocchio the same way, so MuJoCo's
reading of our MJCF is checked against an independent rigid-body library."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from pimd.drivers.models import gr1, h1, h1_figures
from pimd.drivers.mujoco_world import bundled_model
from pimd.robot_config import load_robot_config

GR1_URDF = {"gr1_t1": "gr1t1.urdf", "gr1_t2": "gr1t2.urdf"}
GR1_VARIANT = {"gr1_t1": "T1", "gr1_t2": "T2"}


def fourier_urdf(name: str) -> Path:
    frd = pytest.importorskip("fourier_robot_descriptions", reason="test extra: fourier-robot-descriptions")
    return Path(frd.__file__).parent / "assets" / "base_urdf" / GR1_URDF[name]


def h1_urdf(tmp_path: Path) -> Path:
    """Unitree's table (both sides) as a URDF."""
    links, joints = h1.figures()
    robot = ET.Element("robot", {"name": "h1"})
    for name, (mass, com, i) in links.items():
        inertial = ET.SubElement(ET.SubElement(robot, "link", {"name": name}), "inertial")
        ET.SubElement(inertial, "origin", {"xyz": " ".join(map(repr, com)), "rpy": "0 0 0"})
        ET.SubElement(inertial, "mass", {"value": repr(mass)})
        ET.SubElement(inertial, "inertia", dict(zip(("ixx", "iyy", "izz", "ixy", "ixz", "iyz"), map(repr, i))))
    for name, parent, child, xyz, roll, axis, (lo, hi, effort, velocity) in joints:
        j = ET.SubElement(robot, "joint", {"name": name, "type": "revolute"})
        ET.SubElement(j, "origin", {"xyz": " ".join(map(repr, xyz)), "rpy": f"{roll!r} 0 0"})
        ET.SubElement(j, "parent", {"link": parent})
        ET.SubElement(j, "child", {"link": child})
        ET.SubElement(j, "axis", {"xyz": " ".join(map(str, axis))})
        ET.SubElement(j, "limit", {"lower": repr(lo), "upper": repr(hi), "effort": repr(effort),
                                   "velocity": repr(velocity)})
    path = tmp_path / "h1_from_table.urdf"
    ET.ElementTree(robot).write(path)
    return path


def reference(name: str, tmp_path: Path) -> tuple[pin.Model, dict[str, str]]:
    """Pinocchio's floating-base model of the vendor's file, and our joint name of each of its joints."""
    path = h1_urdf(tmp_path) if name == "h1" else fourier_urdf(name)
    model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    rename = (lambda n: n) if name == "h1" else gr1.joint_name
    return model, {n: rename(n) for n in model.names[2:]}


def load(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(bundled_model(name)))


def body_of(m: mujoco.MjModel, joint: str | None, base: str) -> int:
    return m.body(base).id if joint is None else int(m.jnt_bodyid[m.joint(joint).id])


def mj_inertia(m: mujoco.MjModel, b: int) -> np.ndarray:
    q = m.body_iquat[b]
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, q)
    r = r.reshape(3, 3)
    return r @ np.diag(m.body_inertia[b]) @ r.T


ROBOTS = ["h1", "gr1_t1", "gr1_t2"]
BASE = {"h1": "pelvis", "gr1_t1": "base", "gr1_t2": "base"}


@pytest.mark.parametrize("name", ROBOTS)
def test_every_link_mass_com_and_inertia_within_1_percent(name: str, tmp_path: Path) -> None:
    ref, ours = reference(name, tmp_path)
    m = load(name)
    for jid in range(1, ref.njoints):  # 1: the free base (the vendor's fixed links merged in, as ours)
        inertia = ref.inertias[jid]
        b = body_of(m, None if jid == 1 else ours[ref.names[jid]], BASE[name])
        what = f"{name} body {m.body(b).name}"
        assert m.body_mass[b] == pytest.approx(inertia.mass, rel=0.01), what
        assert np.allclose(m.body_ipos[b], inertia.lever, atol=1e-4), what
        assert np.linalg.norm(mj_inertia(m, b) - inertia.inertia) <= 0.01 * np.linalg.norm(inertia.inertia), what
    assert m.body_subtreemass[0] == pytest.approx(pin.computeTotalMass(ref), rel=1e-4)
    assert m.nu == ref.njoints - 2  # every vendor joint is one of ours, and actuated


@pytest.mark.parametrize("name", ROBOTS)
def test_joint_frames_and_axes_match_at_random_poses(name: str, tmp_path: Path) -> None:
    """Every body's pose relative to the base, at random joint angles, is the vendor's."""
    ref, ours = reference(name, tmp_path)
    data = ref.createData()
    m = load(name)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    base = m.body(BASE[name]).id
    for _ in range(5):
        q = pin.neutral(ref)
        for jid in range(2, ref.njoints):
            j = m.joint(ours[ref.names[jid]])
            angle = rng.uniform(*m.jnt_range[j.id])
            q[ref.joints[jid].idx_q] = angle
            d.qpos[m.jnt_qposadr[j.id]] = angle
        pin.forwardKinematics(ref, data, q)
        mujoco.mj_kinematics(m, d)
        rb = d.xmat[base].reshape(3, 3)
        for jid in range(2, ref.njoints):
            b = body_of(m, ours[ref.names[jid]], BASE[name])
            want = data.oMi[1].actInv(data.oMi[jid])
            assert np.allclose(rb.T @ (d.xpos[b] - d.xpos[base]), want.translation, atol=1e-6), m.body(b).name
            assert np.allclose(rb.T @ d.xmat[b].reshape(3, 3), want.rotation, atol=1e-5), m.body(b).name


def test_gr1_figures_are_the_installed_urdfs() -> None:
    """gr1_figures.py holds Fourier's URDFs figure for figure (links with an inertial, every joint to them)."""
    for name, (links, joints) in {"gr1_t1": (gr1.T1.links, gr1.T1.joints), "gr1_t2": (gr1.T2.links, gr1.T2.joints)}.items():
        root = ET.parse(fourier_urdf(name)).getroot()
        num = lambda s: tuple(float(x) for x in s.split())  # noqa: E731
        want_links = {}
        for link in root.findall("link"):
            i = link.find("inertial")
            if i is not None:
                t = i.find("inertia").attrib
                want_links[link.get("name")] = (float(i.find("mass").get("value")), num(i.find("origin").get("xyz")),
                                                tuple(float(t[k]) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")))
        assert dict(links) == want_links, name
        want_joints = []
        for j in root.findall("joint"):
            if j.find("child").get("link") not in want_links:
                continue
            rpy, lim = num(j.find("origin").get("rpy")), j.find("limit")
            fixed = j.get("type") == "fixed"
            want_joints.append((j.get("name"), j.find("parent").get("link"), j.find("child").get("link"),
                                num(j.find("origin").get("xyz")), rpy[0], None if fixed else num(j.find("axis").get("xyz")),
                                None if fixed else tuple(float(lim.get(k)) for k in ("lower", "upper", "effort", "velocity"))))
            assert rpy[1:] == (0.0, 0.0), j.get("name")
        assert tuple(joints) == tuple(want_joints), name


def test_h1_figures_anchor_the_facts() -> None:
    """A few of Unitree's figures as the facts table quotes them, and their MJCF's joint dynamics."""
    links, joints = h1.figures()
    assert sum(f[0] for f in links.values()) == pytest.approx(51.65, abs=0.01)
    assert links["right_ankle_link"][0] == pytest.approx(0.552, abs=1e-3)
    assert links["pelvis"][2][:3] == pytest.approx((0.045, 0.008, 0.049), abs=6e-4)
    assert links["torso_link"][2][:3] == pytest.approx((0.487, 0.410, 0.128), abs=6e-4)
    assert links["right_hip_pitch_link"][1] == (0.00746, 0.02346, -0.08193)  # the mirror of the left's
    assert dict((j[0], j[6]) for j in joints)["right_shoulder_roll_joint"][:2] == (-3.11, 0.34)
    m = load("h1")
    for j in range(1, m.njnt):
        assert (m.dof_armature[m.jnt_dofadr[j]], m.dof_damping[m.jnt_dofadr[j]], m.dof_frictionloss[m.jnt_dofadr[j]]) == \
            pytest.approx((h1_figures.ARMATURE, h1_figures.DAMPING, h1_figures.FRICTIONLOSS)), m.joint(j).name


def sole_corners(m: mujoco.MjModel, geom: str) -> np.ndarray:
    g = m.geom(geom)
    assert m.geom_type[g.id] == mujoco.mjtGeom.mjGEOM_BOX and np.allclose(m.geom_quat[g.id], (1, 0, 0, 0))
    signs = np.array([[sx, sy, -1] for sx in (-1, 1) for sy in (-1, 1)])
    return m.geom_pos[g.id] + signs * m.geom_size[g.id]


@pytest.mark.parametrize("name", ["gr1_t1", "gr1_t2"])
def test_gr1_soles_cover_the_urdf_foot(name: str) -> None:
    """Fourier's foot collides through two cylinders along x: our box sole is their envelope."""
    root = ET.parse(fourier_urdf(name)).getroot()
    m = load(name)
    for side, p in (("left", "l"), ("right", "r")):
        pts = []
        for c in root.find(f"link[@name='{side}_foot_roll_link']").findall("collision"):
            cyl = c.find("geometry/cylinder")
            x, y, z = (float(v) for v in c.find("origin").get("xyz").split())
            assert c.find("origin").get("rpy").split()[1] == "1.5708"  # along x
            half, r = float(cyl.get("length")) / 2, float(cyl.get("radius"))
            pts += [(x + sx * half, y + sy * r, z - r) for sx in (-1, 1) for sy in (-1, 1)]
        pts = np.array(pts)
        box = sole_corners(m, f"{p}_sole")
        assert np.allclose(box.min(0), pts.min(0), atol=1e-9) and np.allclose(box.max(0)[:2], pts.max(0)[:2], atol=1e-9)


def test_h1_sole_is_the_ankle_mesh_envelope() -> None:
    """Unitree's ankle-link mesh hull (facts: x -0.10..+0.20, y +-0.04, bottom 0.070 below the axis)."""
    m = load("h1")
    for side in ("left", "right"):
        box = sole_corners(m, f"{side}_sole")
        assert np.allclose(box.min(0), (-0.10, -0.04, -0.07)) and np.allclose(box.max(0)[:2], (0.20, 0.04))


@pytest.mark.parametrize("robot,variant,name,want", [("h1", None, "h1", 0.978), ("gr1", "T1", "gr1_t1", 0.901),
                                                     ("gr1", "T2", "gr1_t2", 0.899)])
def test_standing_base_height_at_the_default_pose(robot: str, variant: str | None, name: str, want: float,
                                                  tmp_path: Path) -> None:
    """Base height over flat ground with the default pose's lowest sole corner on it: from the vendor's
    kinematics (Pinocchio) and our sole boxes, and from our MJCF."""
    cfg = load_robot_config(robot, variant)
    ref, ours = reference(name, tmp_path)
    data = ref.createData()
    q = pin.neutral(ref)
    for jid in range(2, ref.njoints):
        q[ref.joints[jid].idx_q] = cfg.default_pose[ours[ref.names[jid]]]
    pin.forwardKinematics(ref, data, q)
    m = load(name)
    lowest = math.inf
    for foot in cfg.model.foot_bodies:
        jid = next(i for i in range(2, ref.njoints) if m.jnt_bodyid[m.joint(ours[ref.names[i]]).id] == m.body(foot).id)
        sole = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(foot).id
                    and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX)
        frame = data.oMi[jid]
        corners = sole_corners(m, m.geom(sole).name) @ frame.rotation.T + frame.translation
        lowest = min(lowest, float(corners[:, 2].min()))
    from_vendor = float(data.oMi[1].translation[2]) - lowest
    d = mujoco.MjData(m)
    for j, v in cfg.default_pose.items():
        d.qpos[m.joint(j).qposadr[0]] = v
    mujoco.mj_kinematics(m, d)
    soles = [g for g in range(m.ngeom) if m.geom_bodyid[g] in {m.body(f).id for f in cfg.model.foot_bodies}
             and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    ours_lowest = min(float((d.xmat[m.geom_bodyid[g]].reshape(3, 3) @ sole_corners(m, m.geom(g).name).T)[2].min()
                            + d.xpos[m.geom_bodyid[g]][2]) for g in soles)
    assert float(d.xpos[m.body(cfg.model.base_body).id][2]) - ours_lowest == pytest.approx(from_vendor, abs=1e-6)
    assert from_vendor == pytest.approx(want, abs=1e-3), from_vendor


@pytest.mark.parametrize("robot,variant,name", [("h1", None, "h1"), ("gr1", "T1", "gr1_t1"), ("gr1", "T2", "gr1_t2"),
                                                ("gr1", "T1", "gr1_t1_closed"), ("gr1", "T2", "gr1_t2_closed")])
def test_config_limits_equal_the_model(robot: str, variant: str | None, name: str) -> None:
    """Ranges and efforts as the model's joints and actuators; velocities as the vendor's figures."""
    cfg = load_robot_config(robot, variant)
    m = load(name)
    built = h1.build() if robot == "h1" else gr1.build(gr1.VARIANTS[name.removesuffix("_closed")])
    velocity = {j.name: j.velocity for j in built.joints()}
    effort = {j.name: j.effort for j in built.joints()}
    actuated = {m.actuator(i).name for i in range(m.nu)}  # the closed chain's ankle joints are passive
    for joint, lim in cfg.limits.items():
        assert tuple(m.jnt_range[m.joint(joint).id]) == (lim.lower, lim.upper), joint
        assert lim.velocity == velocity[joint] and lim.effort == effort[joint], joint
        if joint in actuated:
            assert m.actuator_ctrlrange[m.actuator(joint).id][1] == lim.effort, joint
    assert set(cfg.limits) == {m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
                               and not m.joint(j).name.endswith("_motor")}
    if name.endswith("_closed"):  # the cranks keep the shank's mass where the serial model has it
        serial = load(name.removesuffix("_closed"))
        for p in "lr":
            cranks = sum(m.body(f"{p}_ankle_{rod}_crank").mass[0] for rod in ("upper", "lower"))
            assert m.body(f"{p}_shank_pitch").mass[0] + cranks == pytest.approx(serial.body(f"{p}_shank_pitch").mass[0])
            assert cranks > 0

"""Robot models: load, names and order, limits, masses, actuators, sites, generator parity."""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from pimd.drivers.models import gr1, gr1_closed, h1
from pimd.drivers.models.mjcf import models_dir, to_mjcf
from pimd.drivers.mujoco_world import build_world, bundled_model, spawn_height, spawn_qpos
from pimd.errors import ConfigError
from pimd.terrain import make_terrain

H1_JOINTS = [
    "left_hip_yaw_joint", "left_hip_roll_joint", "left_hip_pitch_joint", "left_knee_joint", "left_ankle_joint",
    "right_hip_yaw_joint", "right_hip_roll_joint", "right_hip_pitch_joint", "right_knee_joint", "right_ankle_joint",
    "torso_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint", "left_elbow_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint", "right_elbow_joint",
]
GR1_JOINTS = [
    "l_hip_roll", "l_hip_yaw", "l_hip_pitch", "l_knee_pitch", "l_ankle_pitch", "l_ankle_roll",
    "r_hip_roll", "r_hip_yaw", "r_hip_pitch", "r_knee_pitch", "r_ankle_pitch", "r_ankle_roll",
    "waist_yaw", "waist_pitch", "waist_roll", "head_yaw", "head_roll", "head_pitch",
    "l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow_pitch", "l_wrist_yaw", "l_wrist_pitch", "l_wrist_roll",
    "r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow_pitch", "r_wrist_yaw", "r_wrist_pitch", "r_wrist_roll",
]
# name -> (joints in order, base body, feet bodies, total mass kg)
ROBOTS = {
    "h1": (H1_JOINTS, "pelvis", ("left_ankle_link", "right_ankle_link"), 51.65),
    "gr1_t1": (GR1_JOINTS, "base", ("l_foot", "r_foot"), 52.83),
    "gr1_t2": (GR1_JOINTS, "base", ("l_foot", "r_foot"), 54.53),
}
# joint -> (range, effort) from the facts files
H1_LIMITS = {
    "left_hip_yaw_joint": ((-0.43, 0.43), 200), "left_hip_roll_joint": ((-0.43, 0.43), 200),
    "left_hip_pitch_joint": ((-1.57, 1.57), 200), "left_knee_joint": ((-0.26, 2.05), 300),
    "left_ankle_joint": ((-0.87, 0.52), 40), "torso_joint": ((-2.35, 2.35), 200),
    "left_shoulder_pitch_joint": ((-2.87, 2.87), 40), "left_shoulder_roll_joint": ((-0.34, 3.11), 40),
    "right_shoulder_roll_joint": ((-3.11, 0.34), 40), "left_shoulder_yaw_joint": ((-1.3, 4.45), 18),
    "right_shoulder_yaw_joint": ((-4.45, 1.3), 18), "left_elbow_joint": ((-1.25, 2.61), 18),
}
GR1_RANGES = {
    "l_hip_roll": (-0.09, 0.79), "r_hip_roll": (-0.79, 0.09), "l_hip_yaw": (-0.7, 0.7), "r_hip_yaw": (-0.7, 0.7),
    "l_hip_pitch": (-1.75, 0.7), "l_knee_pitch": (-0.09, 1.92), "l_ankle_pitch": (-1.05, 0.52),
    "l_ankle_roll": (-0.44, 0.44), "waist_yaw": (-1.05, 1.05), "waist_pitch": (-0.52, 1.22), "waist_roll": (-0.7, 0.7),
}
GR1_EFFORTS = {  # hip roll, yaw, pitch, knee, ankle pitch, ankle roll
    "gr1_t1": (48, 66, 225, 225, 15, 30),
    "gr1_t2": (84.18, 65, 135, 135, 41.67, 41.67),
}


def load(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(bundled_model(name)))


def hinge_names(m: mujoco.MjModel) -> list[str]:
    return [m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]


@pytest.mark.parametrize("name", ROBOTS)
def test_joint_names_order_and_actuators(name: str) -> None:
    joints, base, feet, _ = ROBOTS[name]
    m = load(name)
    # H1's tree is in hardware order; GR-1's follows Fourier's URDF (wrist yaw-roll-pitch, T2's head
    # roll-pitch-yaw), its actuators the hardware order
    assert hinge_names(m) == joints if name == "h1" else sorted(hinge_names(m)) == sorted(joints)
    assert m.opt.timestep == 0.002
    root = m.body(base)
    assert m.jnt_type[root.jntadr[0]] == mujoco.mjtJoint.mjJNT_FREE and m.body_parentid[root.id] == 0
    assert [m.actuator(i).name for i in range(m.nu)] == joints
    for i in range(m.nu):
        assert m.joint(m.actuator_trnid[i, 0]).name == m.actuator(i).name
        lo, hi = m.actuator_ctrlrange[i]
        assert lo == -hi > -1e3 and np.allclose(m.actuator_forcerange[i], (lo, hi))
    for j in joints:
        jid = m.joint(j).id
        assert m.jnt_limited[jid] and 0.005 <= m.dof_armature[m.jnt_dofadr[jid]] <= 0.1
        assert m.dof_damping[m.jnt_dofadr[jid]] > 0
    for f in feet:
        soles = [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(f).id]
        assert soles and all(m.geom_friction[g][0] == pytest.approx(1.0) for g in soles)
    for site in ("imu", "lidar"):
        assert m.site(site).id >= 0


@pytest.mark.parametrize("name", ROBOTS)
def test_total_mass(name: str) -> None:
    assert load(name).body_subtreemass[0] == pytest.approx(ROBOTS[name][3], rel=0.01)


def test_h1_limits_masses_and_imu() -> None:
    m = load("h1")
    for j, (rng, effort) in H1_LIMITS.items():
        assert np.allclose(m.jnt_range[m.joint(j).id], rng), j
        assert m.actuator_ctrlrange[m.actuator(j).id][1] == effort, j
    for j in H1_JOINTS:  # left/right twins: same effort, mirrored roll/yaw ranges
        if j.startswith("left_"):
            twin = j.replace("left_", "right_")
            lo, hi = m.jnt_range[m.joint(j).id]
            mirrored = ("roll" in j) or ("yaw" in j)
            assert np.allclose(m.jnt_range[m.joint(twin).id], (-hi, -lo) if mirrored else (lo, hi)), j
    masses = {"pelvis": 5.39, "left_hip_yaw_link": 2.24, "left_hip_pitch_link": 4.15, "left_knee_link": 1.72,
              "torso_link": 17.79, "right_shoulder_pitch_link": 1.03}
    for body, mass in masses.items():
        assert m.body(body).mass[0] == pytest.approx(mass, rel=0.03), body
    assert m.site("imu").bodyid[0] == m.body("torso_link").id
    assert np.allclose(m.site("imu").pos, (-0.04452, -0.01891, 0.27756))


@pytest.mark.parametrize("name", ["gr1_t1", "gr1_t2"])
def test_gr1_limits_efforts_and_imu(name: str) -> None:
    m = load(name)
    for j, rng in GR1_RANGES.items():
        assert np.allclose(m.jnt_range[m.joint(j).id], rng), j
    for side in "lr":
        legs = ["hip_roll", "hip_yaw", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll"]
        for leg, effort in zip(legs, GR1_EFFORTS[name]):
            assert m.actuator_ctrlrange[m.actuator(f"{side}_{leg}").id][1] == pytest.approx(effort), leg
    for j in GR1_JOINTS:
        if j.startswith("l_"):
            lo, hi = m.jnt_range[m.joint(j).id]
            mirrored = ("roll" in j) or ("yaw" in j)
            assert np.allclose(m.jnt_range[m.joint("r_" + j[2:]).id], (-hi, -lo) if mirrored else (lo, hi)), j
    assert m.site("imu").bodyid[0] == m.body("base").id
    assert np.allclose(m.site("imu").pos, (-0.064772, 0, -0.0596) if name == "gr1_t1" else (0, 0, -0.0596))
    # serial ankle: pitch (y) then roll (x), axes meeting at the ankle centre
    pitch, roll = m.joint("l_ankle_pitch"), m.joint("l_ankle_roll")
    assert np.allclose(m.jnt_axis[pitch.id], (0, 1, 0)) and np.allclose(m.jnt_axis[roll.id], (1, 0, 0))
    assert m.body_parentid[m.body("l_foot").id] == pitch.bodyid[0] and np.allclose(m.body("l_foot").pos, 0)


def test_checked_in_models_match_the_generators() -> None:
    robots = {"h1.xml": h1.build(), **{f"{v.name}.xml": gr1.build(v) for v in gr1.VARIANTS.values()}}
    texts = {name: to_mjcf(robot) for name, robot in robots.items()}
    texts.update({f"{v.name}_closed.xml": gr1_closed.to_closed_mjcf(v) for v in gr1.VARIANTS.values()})
    for filename, text in texts.items():
        assert (models_dir() / filename).read_text() == text, f"{filename}: rerun the generator"


def test_world_builder_errors(tmp_path: Path) -> None:
    flat = make_terrain("flat")
    with pytest.raises(ConfigError, match="missing.xml: robot model file not found"):
        build_world(tmp_path / "missing.xml", flat)
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ConfigError, match="bad.xml: cannot parse robot model"):
        build_world(bad, flat)
    with pytest.raises(ConfigError, match="unknown robot model 'h2'"):
        bundled_model("h2")


def test_world_has_terrain_geoms_and_timestep() -> None:
    terrain = make_terrain("stairs_up")
    m = build_world(bundled_model("gr1_t1"), terrain, timestep=0.001)
    names = [m.geom(i).name for i in range(m.ngeom)]
    assert "terrain_floor" in names and sum(n.startswith("terrain_stairs_up_") for n in names) == len(terrain.boxes)
    assert m.opt.timestep == 0.001


def test_spawn_puts_the_soles_on_the_ground() -> None:
    pose = {"left_hip_pitch_joint": -0.4, "left_knee_joint": 0.8, "left_ankle_joint": -0.4,
            "right_hip_pitch_joint": -0.4, "right_knee_joint": 0.8, "right_ankle_joint": -0.4}
    flat, raised = make_terrain("flat"), make_terrain("stairs_down")
    m = build_world(bundled_model("h1"), raised)
    z_flat = spawn_height(m, flat, "pelvis", pose, clearance=0.0)
    assert spawn_height(m, raised, "pelvis", pose, clearance=0.0) == pytest.approx(z_flat + 1.2)
    d = mujoco.MjData(m)
    d.qpos[:] = spawn_qpos(m, raised, "pelvis", pose, yaw=0.3)
    mujoco.mj_forward(m, d)
    sole = m.geom("left_sole").id
    corners = d.geom_xpos[sole] + (np.array([[sx, sy, -1] for sx in (-1, 1) for sy in (-1, 1)])
                                   * m.geom_size[sole]) @ d.geom_xmat[sole].reshape(3, 3).T
    assert np.allclose(corners[:, 2], 1.201, atol=1e-6)  # flat on the slab, 1 mm clearance
    assert d.qpos[m.joint("left_knee_joint").qposadr[0]] == 0.8
    with pytest.raises(ConfigError, match="no joint 'knee'"):
        spawn_qpos(m, flat, "pelvis", {"knee": 0.1})
    with pytest.raises(ConfigError, match="no body 'torso'"):
        spawn_qpos(m, flat, "torso", pose)

"""Fourier GR-1 (T1, T2) with the serial ankle, from Fourier's URDFs (gr1_figures.py).

Run `python -m pimd.drivers.models.gr1` to rewrite config/models/gr1_t1.xml and gr1_t2.xml, and
their closed-chain-ankle twins gr1_t{1,2}_closed.xml (drivers/models/gr1_closed.py).
Every link's mass, centre of mass and inertia tensor, every joint frame (the knee's and T2's
ankle's lateral offsets included), axis, range, effort and velocity are Fourier's. The ankle is
pitch (y) then roll (x), both actuated, their axes meeting at the ankle centre (as in the URDF).
Ours: the collision shapes (box soles over the URDF's two foot cylinders), sites, joint dynamics.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from pimd.drivers.models import gr1_figures as fig
from pimd.drivers.models.mjcf import Geom, Robot, Site, write
from pimd.drivers.models.urdf_tree import Extras, JointFigures, build_tree

LIGHT_ARMATURE = 0.01  # arms, wrists, head
LEG_ARMATURE = 0.02  # legs and waist
DAMPING = 0.3  # N*m*s/rad, for numerical stability only
# Hardware (SDK) order: the actuators' order, and the order of each body's children.
JOINT_ORDER = (
    "l_hip_roll", "l_hip_yaw", "l_hip_pitch", "l_knee_pitch", "l_ankle_pitch", "l_ankle_roll",
    "r_hip_roll", "r_hip_yaw", "r_hip_pitch", "r_knee_pitch", "r_ankle_pitch", "r_ankle_roll",
    "waist_yaw", "waist_pitch", "waist_roll", "head_yaw", "head_roll", "head_pitch",
    "l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow_pitch", "l_wrist_yaw", "l_wrist_pitch",
    "l_wrist_roll", "r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow_pitch", "r_wrist_yaw",
    "r_wrist_pitch", "r_wrist_roll",
)


@dataclass(frozen=True)
class Variant:
    name: str
    links: MappingProxyType  # URDF link -> urdf_tree.LinkFigures
    joints: tuple[JointFigures, ...]

    def joint(self, ours: str) -> JointFigures:
        return next(j for j in self.joints if joint_name(j[0]) == ours)

    @property
    def ankle_pitch(self) -> float:  # N*m, the serial ankle's efforts (the closed chain sizes its motors on them)
        return self.joint("l_ankle_pitch")[6][2]

    @property
    def ankle_roll(self) -> float:
        return self.joint("l_ankle_roll")[6][2]


T1 = Variant("gr1_t1", MappingProxyType(fig.T1_LINKS), fig.T1_JOINTS)
T2 = Variant("gr1_t2", MappingProxyType(fig.T2_LINKS), fig.T2_JOINTS)
VARIANTS = {v.name: v for v in (T1, T2)}


def body_name(urdf_link: str) -> str:
    """Our body for a URDF link: base_link -> base, left_thigh_roll_link -> l_thigh_roll, the foot roll
    link -> l_foot, waist_roll_link (with the fixed torso_link merged in) -> torso."""
    special = {"base_link": "base", "waist_roll_link": "torso", "left_foot_roll_link": "l_foot",
               "right_foot_roll_link": "r_foot", "waist_yaw_link": "waist_yaw_link", "waist_pitch_link": "waist_pitch_link"}
    if urdf_link in special:
        return special[urdf_link]
    n = urdf_link.removesuffix("_link")
    return "l_" + n[5:] if n.startswith("left_") else "r_" + n[6:] if n.startswith("right_") else n


def joint_name(urdf_joint: str) -> str:
    n = urdf_joint.removesuffix("_joint")
    return "l_" + n[5:] if n.startswith("left_") else "r_" + n[6:] if n.startswith("right_") else n


def _armature(joint: str) -> float:
    return LEG_ARMATURE if any(k in joint for k in ("hip", "knee", "ankle", "waist")) else LIGHT_ARMATURE


def _extras(v: Variant) -> dict[str, Extras]:
    head = "head_pitch" if v.name == "gr1_t1" else "head_yaw"  # the head's last link: T1 yaw-roll-pitch, T2 roll-pitch-yaw
    out = {
        "base": Extras((Geom("box", (0.07, 0.11, 0.05), pos=(0, 0, -0.02), name="pelvis"),),
                       (Site("imu", next(j[3] for j in v.joints if j[0].lower() == "imu_joint")),)),
        "waist_yaw_link": Extras((Geom("cylinder", (0.05, 0.03), pos=(0, 0, 0.04)),)),
        "torso": Extras((Geom("box", (0.08, 0.12, 0.15), pos=(0, 0, 0.17), name="torso"),)),
        # the URDF's head sphere, and the Mid-360 in it (position approximate)
        head: Extras((Geom("sphere", (0.119 if v.name == "gr1_t2" else 0.109,), pos=(0.018, 0, 0.094 if v.name == "gr1_t2" else -0.013),
                           name="head"),), (Site("lidar", (0.06, 0, 0.14 if v.name == "gr1_t2" else 0.04)),)),
    }
    for p, s in (("l", 1.0), ("r", -1.0)):
        out |= {
            # the URDF foot: two cylinders r 0.02 along x at y +-0.02, x -0.07..0.17, bottom 0.055 below
            # the ankle centre; one box over them (pimd.kinematics reads box soles)
            f"{p}_foot": Extras((Geom("box", (0.12, 0.04, 0.0125), pos=(0.05, 0, -0.0425), name=f"{p}_sole"),)),
            f"{p}_thigh_yaw": Extras((Geom("cylinder", (0.05, 0.035), pos=(0, s * 0.02, -0.06)),)),
            f"{p}_thigh_pitch": Extras((Geom("capsule", (0.06,), fromto=(0, -s * 0.03, -0.04, 0, -s * 0.03, -0.3)),)),
            f"{p}_shank_pitch": Extras((Geom("capsule", (0.045,), fromto=(0, 0, -0.03, 0, 0, -0.28)),)),
            f"{p}_upper_arm_pitch": Extras((Geom("cylinder", (0.045, 0.035), pos=(0, s * 0.035, 0)),)),
            f"{p}_upper_arm_roll": Extras((Geom("capsule", (0.045,), fromto=(0, s * 0.03, 0, 0, s * 0.03, -0.06)),)),
            f"{p}_upper_arm_yaw": Extras((Geom("capsule", (0.036,), fromto=(0, 0, -0.02, 0, 0, -0.16)),)),
            f"{p}_lower_arm_pitch": Extras((Geom("capsule", (0.035,), fromto=(0, 0, 0, 0, 0, -0.05)),)),
            f"{p}_hand_yaw": Extras((Geom("capsule", (0.04,), fromto=(0, 0, -0.02, 0, 0, -0.14)),)),
            f"{p}_hand_pitch": Extras((Geom("box", (0.02, 0.04, 0.06), pos=(0, 0, -0.07)),)),
        }
    return out


def build(v: Variant, shank_mass_removed: float = 0.0) -> Robot:
    """shank_mass_removed: kg taken out of each shank (the closed chain's cranks), its COM kept."""
    shank = v.links["left_shank_pitch_link"][0]
    scale = 1.0 - shank_mass_removed / shank
    root = build_tree(v.links, v.joints, "base_link", body_name, joint_name, _armature, _extras(v), JOINT_ORDER,
                      mass_scale={"l_shank_pitch": scale, "r_shank_pitch": scale})
    return Robot(
        v.name, root, spawn_z=0.9, damping=DAMPING, actuator_order=JOINT_ORDER,
        comments=(
            f"Fourier GR-1 {v.name[-2:].upper()} from Fourier's URDF (fourier-robot-descriptions base_urdf/"
            f"gr1{v.name[-2:]}.urdf): pimd.drivers.models.gr1_figures.",
            "Serial ankle (pitch then roll, actuated). Collision: our capsules and boxes, box soles over the URDF's",
            "foot cylinders; no self-collision. Armature 0.02 legs and waist, 0.01 elsewhere; damping 0.3.",
        ),
    )


def main() -> None:
    from pimd.drivers.models.gr1_closed import write_closed  # it builds on this module

    for v in VARIANTS.values():
        print(write(build(v), f"{v.name}.xml"))
        print(write_closed(v))


if __name__ == "__main__":
    main()

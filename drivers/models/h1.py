"""Approximate Unitree H1 model (capsules and boxes) from the published figures.

Run `python -m pimd.drivers.models.h1` to rewrite config/models/h1.xml.
Figures: shared/facts/unitree-h1.md (older 51.5 kg URDF masses).
"""
from __future__ import annotations

from pimd.drivers.models.mjcf import Geom, Joint, Link, Robot, Site, mirror_range, write

HIP_R = (-0.43, 0.43)
HIP_Y = (-0.43, 0.43)
SHOULDER_ROLL_L = (-0.34, 3.11)
SHOULDER_YAW_L = (-1.3, 4.45)
SHOULDER_TILT = 0.436  # rad: the shoulder pitch axes are rolled outwards about x
ARM_ARMATURE = 0.01


def _leg(side: str, s: float) -> Link:
    """s = +1 for the left leg, -1 for the right (y positions and roll/yaw ranges mirror)."""
    rng = (lambda r: r) if s > 0 else mirror_range
    sole = Geom("box", (0.1, 0.03, 0.01), pos=(0.05, 0.0, -0.06), name=f"{side}_sole")
    foot = Link(
        f"{side}_ankle_link", (0, 0, -0.4), 0.45, (0.05, 0, -0.045), (0.1, 0.03, 0.02),
        Joint(f"{side}_ankle_joint", (0, 1, 0), (-0.87, 0.52), 40.0),
        geoms=(sole, Geom("capsule", (0.02,), fromto=(0, 0, 0, 0.05, 0, -0.045))),
    )
    shank = Link(
        f"{side}_knee_link", (0, 0, -0.4), 1.72, (0, 0, -0.14), (0.04, 0.04, 0.2),
        Joint(f"{side}_knee_joint", (0, 1, 0), (-0.26, 2.05), 300.0),
        geoms=(Geom("capsule", (0.035,), fromto=(0, 0, 0, 0, 0, -0.36)),),
        children=(foot,),
    )
    thigh = Link(
        f"{side}_hip_pitch_link", (0, s * 0.1154, 0), 4.15, (0.007, -s * 0.02, -0.1), (0.05, 0.05, 0.2),
        Joint(f"{side}_hip_pitch_joint", (0, 1, 0), (-1.57, 1.57), 200.0),
        geoms=(Geom("capsule", (0.045,), fromto=(0, 0, 0, 0, 0, -0.36)),),
        children=(shank,),
    )
    roll = Link(
        f"{side}_hip_roll_link", (0.0395, 0, 0), 2.23, (-0.006, s * 0.03, 0), (0.05, 0.05, 0.05),
        Joint(f"{side}_hip_roll_joint", (1, 0, 0), rng(HIP_R), 200.0),
        geoms=(Geom("cylinder", (0.05, 0.03), pos=(0, s * 0.03, 0)),),
        children=(thigh,),
    )
    return Link(
        f"{side}_hip_yaw_link", (0, s * 0.0875, -0.1742), 2.24, (-0.049, 0, 0.007), (0.05, 0.04, 0.05),
        Joint(f"{side}_hip_yaw_joint", (0, 0, 1), rng(HIP_Y), 200.0),
        geoms=(Geom("cylinder", (0.055, 0.035), pos=(-0.05, 0, 0)),),
        children=(roll,),
    )


def _arm(side: str, s: float) -> Link:
    rng = (lambda r: r) if s > 0 else mirror_range
    elbow = Link(
        f"{side}_elbow_link", (0.0185, 0, -0.198), 0.67, (0.15, 0, -0.015), (0.14, 0.025, 0.025),
        Joint(f"{side}_elbow_joint", (0, 1, 0), (-1.25, 2.61), 18.0, ARM_ARMATURE),
        geoms=(Geom("capsule", (0.025,), fromto=(0, 0, 0, 0.28, 0, -0.015)),),
    )
    yaw = Link(
        f"{side}_shoulder_yaw_link", (0, 0, -0.134), 0.84, (0.01, 0, -0.15), (0.03, 0.03, 0.1),
        Joint(f"{side}_shoulder_yaw_joint", (0, 0, 1), rng(SHOULDER_YAW_L), 18.0, ARM_ARMATURE),
        geoms=(Geom("capsule", (0.03,), fromto=(0, 0, 0.05, 0, 0, -0.2)),),
        children=(elbow,),
    )
    roll = Link(
        f"{side}_shoulder_roll_link", (-0.0055, s * 0.0565, -0.0165), 0.79, (0, 0, -0.09), (0.03, 0.03, 0.06),
        Joint(f"{side}_shoulder_roll_joint", (1, 0, 0), rng(SHOULDER_ROLL_L), 40.0, ARM_ARMATURE),
        roll=-s * SHOULDER_TILT,  # undo the pitch link's tilt: the arm hangs straight down
        geoms=(Geom("capsule", (0.04,), fromto=(0, 0, 0, 0, 0, -0.06)),),
        children=(yaw,),
    )
    return Link(
        f"{side}_shoulder_pitch_link", (0.0055, s * 0.155, 0.43), 1.03, (0.005, s * 0.05, -0.015), (0.04, 0.04, 0.04),
        Joint(f"{side}_shoulder_pitch_joint", (0, 1, 0), (-2.87, 2.87), 40.0, ARM_ARMATURE),
        roll=s * SHOULDER_TILT,
        children=(roll,),
    )


def build() -> Robot:
    torso = Link(
        "torso_link", (0, 0, 0), 17.79, (0, 0, 0.2), (0.08, 0.11, 0.22),
        Joint("torso_joint", (0, 0, 1), (-2.35, 2.35), 200.0),
        geoms=(
            Geom("box", (0.08, 0.11, 0.2), pos=(0, 0, 0.24), name="torso"),
            Geom("sphere", (0.08,), pos=(0.04, 0, 0.66), name="head"),
        ),
        sites=(
            Site("imu", (-0.0445, -0.0189, 0.2776)),
            Site("lidar", (0.06, 0, 0.68)),  # Mid-360 in the head, position approximate
        ),
        children=(_arm("left", 1.0), _arm("right", -1.0)),
    )
    pelvis = Link(
        "pelvis", (0, 0, 0), 5.39, (0, 0, -0.045), (0.06, 0.12, 0.07),
        geoms=(Geom("box", (0.06, 0.12, 0.05), pos=(0, 0, -0.06), name="pelvis"),),
        children=(_leg("left", 1.0), _leg("right", -1.0), torso),
    )
    return Robot(
        "h1", pelvis, spawn_z=1.0,
        comments=(
            "Approximate Unitree H1 (51.5 kg URDF masses). Link inertias are solid-box estimates.",
            "Collision: box soles 0.2 x 0.06 m, 0.07 m below the ankle axis; no self-collision.",
        ),
    )


def main() -> None:
    print(write(build(), "h1.xml"))


if __name__ == "__main__":
    main()

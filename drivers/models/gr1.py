"""Approximate Fourier GR-1 models (T1, T2) with the serial ankle, from one source.

Run `python -m pimd.drivers.models.gr1` to rewrite config/models/gr1_t1.xml and gr1_t2.xml, and
their closed-chain-ankle twins gr1_t{1,2}_closed.xml (drivers/models/gr1_closed.py).
Figures: shared/facts/fourier-gr1.md. The ankle is pitch (y) then roll (x), both
actuated directly, their axes meeting at the ankle centre (as in the public models).
"""
from __future__ import annotations

from dataclasses import dataclass

from pimd.drivers.models.mjcf import Geom, Joint, Link, Robot, Site, mirror_range, write

LIGHT_ARMATURE = 0.01  # arms, wrists, head


@dataclass(frozen=True)
class Variant:
    name: str
    # Leg efforts (N*m) from the facts table.
    hip_roll: float
    hip_yaw: float
    hip_pitch: float
    knee: float
    ankle_pitch: float
    ankle_roll: float
    # Link masses (kg) that differ between variants; T2 carries heavier leg actuators.
    base_mass: float
    hip_roll_mass: float
    shank_mass: float
    foot_mass: float


T1 = Variant("gr1_t1", 48.0, 66.0, 225.0, 225.0, 15.0, 30.0, 3.7, 1.2, 2.5, 0.6)
T2 = Variant("gr1_t2", 84.2, 65.0, 135.0, 135.0, 41.7, 41.7, 3.8, 1.6, 2.8, 0.7)
VARIANTS = {v.name: v for v in (T1, T2)}

# Not in the published figures: plausible values for FSA-class actuators (both variants).
WAIST_EFFORT = 66.0
SHOULDER_EFFORT = 38.0
UPPER_ARM_EFFORT = 30.0  # shoulder yaw, elbow
WRIST_EFFORT = 10.0
HEAD_EFFORT = 10.0


def _leg(v: Variant, p: str, s: float) -> Link:
    """p = "l"/"r", s = +1/-1: y positions and roll/yaw ranges mirror."""
    rng = (lambda r: r) if s > 0 else mirror_range
    sole = Geom("box", (0.12, 0.04, 0.0125), pos=(0.05, 0, -0.0425), name=f"{p}_sole")
    foot = Link(
        f"{p}_foot", (0, 0, 0), v.foot_mass, (0.04, 0, -0.035), (0.12, 0.04, 0.03),
        Joint(f"{p}_ankle_roll", (1, 0, 0), rng((-0.44, 0.44)), v.ankle_roll),
        geoms=(sole,),
    )
    ankle = Link(
        f"{p}_foot_pitch", (0, 0, -0.34), 0.1, (0, 0, 0), (0.02, 0.02, 0.02),
        Joint(f"{p}_ankle_pitch", (0, 1, 0), (-1.05, 0.52), v.ankle_pitch),
        children=(foot,),
    )
    shank = Link(
        f"{p}_shank_pitch", (0, 0, -0.36), v.shank_mass, (0, 0, -0.12), (0.045, 0.045, 0.17),
        Joint(f"{p}_knee_pitch", (0, 1, 0), (-0.09, 1.92), v.knee),
        geoms=(Geom("capsule", (0.04,), fromto=(0, 0, 0, 0, 0, -0.3)),),
        children=(ankle,),
    )
    thigh = Link(
        f"{p}_thigh_pitch", (0, s * 0.0223, -0.0705), 8.0, (0, 0, -0.1), (0.065, 0.065, 0.18),
        Joint(f"{p}_hip_pitch", (0, 1, 0), (-1.75, 0.7), v.hip_pitch),
        geoms=(Geom("capsule", (0.06,), fromto=(0, 0, 0, 0, 0, -0.33)),),
        children=(shank,),
    )
    yaw = Link(
        f"{p}_thigh_yaw", (0, 0, -0.07), 3.2, (0, s * 0.01, -0.04), (0.05, 0.05, 0.05),
        Joint(f"{p}_hip_yaw", (0, 0, 1), (-0.7, 0.7), v.hip_yaw),
        geoms=(Geom("cylinder", (0.05, 0.035), pos=(0, 0, -0.035)),),
        children=(thigh,),
    )
    return Link(
        f"{p}_thigh_roll", (-0.0025, s * 0.105, -0.0276), v.hip_roll_mass, (0, 0, -0.03), (0.04, 0.04, 0.04),
        Joint(f"{p}_hip_roll", (1, 0, 0), rng((-0.09, 0.79)), v.hip_roll),
        children=(yaw,),
    )


def _arm(p: str, s: float) -> Link:
    rng = (lambda r: r) if s > 0 else mirror_range
    a = LIGHT_ARMATURE
    hand = Link(
        f"{p}_hand_roll", (0, 0, 0), 0.4, (0, 0, -0.06), (0.02, 0.04, 0.06),
        Joint(f"{p}_wrist_roll", (1, 0, 0), rng((-0.61, 0.61)), WRIST_EFFORT, a),
        geoms=(Geom("box", (0.02, 0.04, 0.06), pos=(0, 0, -0.07)),),
    )
    wrist_pitch = Link(
        f"{p}_hand_pitch", (0, 0, -0.12), 0.2, (0, 0, 0), (0.02, 0.02, 0.02),
        Joint(f"{p}_wrist_pitch", (0, 1, 0), (-0.61, 0.61), WRIST_EFFORT, a),
        children=(hand,),
    )
    wrist_yaw = Link(
        f"{p}_hand_yaw", (0, 0, -0.1), 0.4, (0, 0, -0.06), (0.03, 0.03, 0.06),
        Joint(f"{p}_wrist_yaw", (0, 0, 1), rng((-2.97, 2.97)), WRIST_EFFORT, a),
        geoms=(Geom("capsule", (0.03,), fromto=(0, 0, 0, 0, 0, -0.12)),),
        children=(wrist_pitch,),
    )
    elbow = Link(
        f"{p}_lower_arm_pitch", (0, 0, -0.16), 0.6, (0, 0, -0.05), (0.035, 0.035, 0.05),
        Joint(f"{p}_elbow_pitch", (0, 1, 0), (-2.27, 2.27), UPPER_ARM_EFFORT, a),
        geoms=(Geom("capsule", (0.035,), fromto=(0, 0, 0, 0, 0, -0.1)),),
        children=(wrist_yaw,),
    )
    upper = Link(
        f"{p}_upper_arm_yaw", (0, 0, -0.1), 0.8, (0, 0, -0.07), (0.04, 0.04, 0.08),
        Joint(f"{p}_shoulder_yaw", (0, 0, 1), rng((-2.97, 2.97)), UPPER_ARM_EFFORT, a),
        geoms=(Geom("capsule", (0.04,), fromto=(0, 0, 0, 0, 0, -0.16)),),
        children=(elbow,),
    )
    roll = Link(
        f"{p}_upper_arm_roll", (0, s * 0.07, 0), 1.0, (0, 0, -0.04), (0.045, 0.045, 0.05),
        Joint(f"{p}_shoulder_roll", (1, 0, 0), rng((-0.57, 3.27)), SHOULDER_EFFORT, a),
        geoms=(Geom("capsule", (0.045,), fromto=(0, 0, 0, 0, 0, -0.1)),),
        children=(upper,),
    )
    return Link(
        f"{p}_upper_arm_pitch", (0, s * 0.13, 0.275), 1.0, (0, s * 0.04, 0), (0.045, 0.045, 0.045),
        Joint(f"{p}_shoulder_pitch", (0, 1, 0), (-2.79, 1.92), SHOULDER_EFFORT, a),
        geoms=(Geom("cylinder", (0.045, 0.035), pos=(0, s * 0.035, 0)),),
        children=(roll,),
    )


def _head() -> Link:
    a = LIGHT_ARMATURE
    head = Link(
        "head_pitch", (0, 0, 0.04), 0.8, (0.02, 0, 0.09), (0.08, 0.07, 0.09),
        Joint("head_pitch", (0, 1, 0), (-0.52, 0.52), HEAD_EFFORT, a),
        geoms=(Geom("sphere", (0.09,), pos=(0.02, 0, 0.1), name="head"),),
        sites=(Site("lidar", (0.06, 0, 0.15)),),  # sensor in the head, position approximate
    )
    roll = Link(
        "head_roll", (0, 0, 0.03), 0.2, (0, 0, 0.02), (0.02, 0.02, 0.02),
        Joint("head_roll", (1, 0, 0), (-0.35, 0.35), HEAD_EFFORT, a),
        children=(head,),
    )
    return Link(
        "head_yaw", (0, 0, 0.33), 0.2, (0, 0, 0.02), (0.03, 0.03, 0.03),
        Joint("head_yaw", (0, 0, 1), (-2.71, 2.71), HEAD_EFFORT, a),
        geoms=(Geom("capsule", (0.03,), fromto=(0, 0, 0, 0, 0, 0.06)),),
        children=(roll,),
    )


def build(v: Variant) -> Robot:
    torso = Link(
        "torso", (0, 0, 0.05), 6.4, (0, 0, 0.16), (0.09, 0.13, 0.16),
        Joint("waist_roll", (1, 0, 0), (-0.7, 0.7), WAIST_EFFORT),
        geoms=(Geom("box", (0.08, 0.12, 0.15), pos=(0, 0, 0.17), name="torso"),),
        children=(_head(), _arm("l", 1.0), _arm("r", -1.0)),
    )
    waist_pitch = Link(
        "waist_pitch_link", (0, 0, 0.04), 0.7, (0, 0, 0.02), (0.05, 0.05, 0.03),
        Joint("waist_pitch", (0, 1, 0), (-0.52, 1.22), WAIST_EFFORT),
        children=(torso,),
    )
    waist_yaw = Link(
        "waist_yaw_link", (0, 0, 0.065), 0.8, (0, 0, 0.02), (0.05, 0.05, 0.03),
        Joint("waist_yaw", (0, 0, 1), (-1.05, 1.05), WAIST_EFFORT),
        geoms=(Geom("cylinder", (0.05, 0.03), pos=(0, 0, 0.02)),),
        children=(waist_pitch,),
    )
    base = Link(
        "base", (0, 0, 0), v.base_mass, (0, 0, -0.02), (0.07, 0.12, 0.06),
        geoms=(Geom("box", (0.07, 0.11, 0.05), pos=(0, 0, -0.02), name="pelvis"),),
        sites=(Site("imu", (-0.0648, 0, -0.0596)),),
        children=(_leg(v, "l", 1.0), _leg(v, "r", -1.0), waist_yaw),
    )
    return Robot(
        v.name, base, spawn_z=0.9,
        comments=(
            f"Approximate Fourier GR-1 {v.name[-2:].upper()} with the serial ankle (pitch then roll, actuated).",
            "Leg efforts from the published table. Waist 66, shoulder pitch/roll 38, shoulder yaw and",
            "elbow 30, wrists 10, head 10 N*m, and the arm, wrist and head ranges are plausible fill-ins:",
            "no published figure. Link inertias are solid-box estimates; no self-collision.",
        ),
    )


def main() -> None:
    from pimd.drivers.models.gr1_closed import write_closed  # it builds on this module

    for v in VARIANTS.values():
        print(write(build(v), f"{v.name}.xml"))
        print(write_closed(v))


if __name__ == "__main__":
    main()

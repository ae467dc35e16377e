"""Unitree H1 from Unitree's own figures (h1_figures.py: their URDF and MJCF).

Run `python -m pimd.drivers.models.h1` to rewrite config/models/h1.xml.
Every link's mass, centre of mass and inertia tensor, every joint frame, axis, range, effort
and velocity are Unitree's; so are the joint dynamics (armature, damping, friction loss of
their MJCF). Ours: the collision shapes (capsules, boxes), the sites, no self-collision.
"""
from __future__ import annotations

from pimd.drivers.models import h1_figures as fig
from pimd.drivers.models.mjcf import Geom, Robot, Site, mirror_range, write
from pimd.drivers.models.urdf_tree import Extras, JointFigures, LinkFigures, build_tree

# The foot: Unitree collides the whole ankle-link mesh (their URDF, and so their training); its
# hull spans x -0.10..+0.20, y +-0.04 about the ankle axis, bottom 0.070 below it. A box over that
# envelope is what the mesh offers the ground on flat terrain (menagerie's capsules, x -0.05..0.15,
# are 0.1 m shorter: a walker trained on the mesh would find its toes and heels missing).
SOLE_HALF = (0.15, 0.04, 0.01)
SOLE_POS = (0.05, 0.0, -0.06)


def _mirror_link(f: LinkFigures) -> LinkFigures:
    mass, (x, y, z), (ixx, iyy, izz, ixy, ixz, iyz) = f
    return mass, (x, -y, z), (ixx, iyy, izz, -ixy, ixz, -iyz)


def _mirror_joint(j: JointFigures) -> JointFigures:
    name, parent, child, (x, y, z), roll, axis, lim = j
    assert axis is not None and lim is not None
    lo, hi = mirror_range((lim[0], lim[1])) if axis[1] == 0 else (lim[0], lim[1])  # roll, yaw axes mirror
    right = lambda s: s.replace("left_", "right_")  # noqa: E731
    return right(name), right(parent), right(child), (x, -y, z), -roll, axis, (lo, hi, lim[2], lim[3])


def figures() -> tuple[dict[str, LinkFigures], tuple[JointFigures, ...]]:
    """Unitree's table with the right side made from the left (the file's right side is its mirror)."""
    links = dict(fig.LINKS)
    links.update({k.replace("left_", "right_"): _mirror_link(v) for k, v in fig.LINKS.items() if k.startswith("left_")})
    left_leg = tuple(j for j in fig.JOINTS if j[0].startswith("left_") and j[1] != "torso_link"
                     and not j[0].startswith("left_shoulder") and not j[0].startswith("left_elbow"))
    left_arm = tuple(j for j in fig.JOINTS if j[0].startswith(("left_shoulder", "left_elbow")))
    torso = tuple(j for j in fig.JOINTS if j[0] == "torso_joint")
    joints = (left_leg + tuple(_mirror_joint(j) for j in left_leg) + torso
              + left_arm + tuple(_mirror_joint(j) for j in left_arm))
    return links, joints


def _extras() -> dict[str, Extras]:
    out = {
        "pelvis": Extras((Geom("box", (0.06, 0.12, 0.05), pos=(0, 0, -0.06), name="pelvis"),)),
        "torso_link": Extras(
            (Geom("box", (0.08, 0.11, 0.2), pos=(0, 0, 0.24), name="torso"),
             Geom("sphere", (0.08,), pos=(0.04, 0, 0.66), name="head")),
            (Site("imu", fig.IMU[1]), Site("lidar", (0.06, 0, 0.68))),  # Mid-360 in the head, position approximate
        ),
    }
    for side, s in (("left", 1.0), ("right", -1.0)):
        out |= {
            f"{side}_hip_yaw_link": Extras((Geom("cylinder", (0.055, 0.035), pos=(-0.05, 0, 0)),)),
            f"{side}_hip_roll_link": Extras((Geom("cylinder", (0.05, 0.03), pos=(0, s * 0.03, 0)),)),
            f"{side}_hip_pitch_link": Extras((Geom("capsule", (0.045,), fromto=(0, 0, 0, 0, 0, -0.36)),)),
            f"{side}_knee_link": Extras((Geom("capsule", (0.035,), fromto=(0, 0, 0, 0, 0, -0.36)),)),
            f"{side}_ankle_link": Extras((Geom("box", SOLE_HALF, pos=SOLE_POS, name=f"{side}_sole"),
                                          Geom("capsule", (0.02,), fromto=(0, 0, 0, 0.05, 0, -0.045)))),
            f"{side}_shoulder_roll_link": Extras((Geom("capsule", (0.04,), fromto=(0, 0, 0, 0, 0, -0.06)),)),
            f"{side}_shoulder_yaw_link": Extras((Geom("capsule", (0.03,), fromto=(0, 0, 0.05, 0, 0, -0.2)),)),
            f"{side}_elbow_link": Extras((Geom("capsule", (0.025,), fromto=(0, 0, 0, 0.28, 0, -0.015)),)),
        }
    return out


def build() -> Robot:
    links, joints = figures()
    root = build_tree(links, joints, "pelvis", body_name=lambda n: n, joint_name=lambda n: n,
                      armature=lambda _: fig.ARMATURE, extras=_extras())
    return Robot(
        "h1", root, spawn_z=1.0, damping=fig.DAMPING, frictionloss=fig.FRICTIONLOSS,
        comments=(
            "Unitree H1 from Unitree's figures (unitree_rl_gym h1.urdf: links, joints; h1.xml: armature,",
            "damping, friction loss): pimd.drivers.models.h1_figures. Collision: our capsules and boxes;",
            "box soles 0.30 x 0.08 m over the ankle mesh's envelope, 0.07 m below the ankle axis; no self-collision.",
        ),
    )


def main() -> None:
    print(write(build(), "h1.xml"))


if __name__ == "__main__":
    main()

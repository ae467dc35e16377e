"""A vendor's URDF figures (h1_figures.py, gr1_figures.py) as our Link tree.

Each URDF link becomes one body whose frame is the link's (the joint's child frame), with the
link's mass, centre of mass and full inertia tensor; a link on a fixed joint is merged into its
parent (its inertia moved there by the parallel-axis theorem, its child joints re-hung), as
MuJoCo and Pinocchio do. Our own additions (collision geoms, sites) are given per body.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from pimd.drivers.models.mjcf import Geom, Inertia, Joint, Link, Site, Vec3

LinkFigures = tuple[float, Vec3, Inertia]  # mass, COM, inertia about the COM
# name, parent, child, origin xyz, origin roll, axis (None: fixed), (lower, upper, effort, velocity) (None: fixed)
JointFigures = tuple[str, str, str, Vec3, float, "Vec3 | None", "tuple[float, float, float, float] | None"]


@dataclass(frozen=True)
class Extras:
    geoms: tuple[Geom, ...] = ()
    sites: tuple[Site, ...] = ()


def _tensor(i: Inertia) -> np.ndarray:
    ixx, iyy, izz, ixy, ixz, iyz = i
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def merge(a: LinkFigures, b: LinkFigures, offset: Vec3) -> LinkFigures:
    """Link b, its frame at `offset` (no rotation) in link a's frame, merged into a."""
    (ma, ca, ia), (mb, cb, ib) = a, b
    ca, cb = np.array(ca), np.array(cb) + np.array(offset)
    m = ma + mb
    c = (ma * ca + mb * cb) / m

    def shifted(i: Inertia, mass: float, d: np.ndarray) -> np.ndarray:
        return _tensor(i) + mass * (float(d @ d) * np.eye(3) - np.outer(d, d))

    t = shifted(ia, ma, ca - c) + shifted(ib, mb, cb - c)
    return m, tuple(float(x) for x in c), (t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[0, 2], t[1, 2])


def build_tree(links: Mapping[str, LinkFigures], joints: tuple[JointFigures, ...], root: str,
               body_name: Callable[[str], str], joint_name: Callable[[str], str], armature: Callable[[str], float],
               extras: Mapping[str, Extras] = {}, order: tuple[str, ...] = (),
               mass_scale: Mapping[str, float] = {}) -> Link:
    """The tree under URDF link `root`. Bodies and joints get our names (body_name, joint_name of the
    URDF's); a body's children come in `order` (our joint names), then the file's order.
    mass_scale scales a body's (our name) mass and inertia, its COM kept."""
    children: dict[str, list[JointFigures]] = {}
    for j in joints:
        children.setdefault(j[1], []).append(j)

    def gathered(link: str) -> tuple[LinkFigures, list[tuple[JointFigures, Vec3]]]:
        """The link with its fixed descendants merged in; its moving child joints, each with the
        offset of the (merged) link it hangs from."""
        fig, moving = links[link], []
        for j in children.get(link, []):
            name, _, child, xyz, roll, axis, _lim = j
            if axis is not None:
                moving.append((j, (0.0, 0.0, 0.0)))
                continue
            if roll:
                raise ValueError(f"fixed joint {name}: a rotated fixed joint is not supported")
            sub, sub_moving = gathered(child)
            fig = merge(fig, sub, xyz)
            moving += [(sj, tuple(float(a + b) for a, b in zip(xyz, off))) for sj, off in sub_moving]
        return fig, moving

    def make(link: str, joint: Joint | None, pos: Vec3, roll: float) -> Link:
        (mass, com, inertia), moving = gathered(link)
        name = body_name(link)
        k = mass_scale.get(name, 1.0)
        rank = {n: i for i, n in enumerate(order)}
        moving.sort(key=lambda jo: rank.get(joint_name(jo[0][0]), len(rank)))
        kids = []
        for (jname, _, child, xyz, jroll, axis, lim), off in moving:
            assert axis is not None and lim is not None
            ours = joint_name(jname)
            lo, hi, effort, velocity = lim
            kids.append(make(child, Joint(ours, axis, (lo, hi), effort, armature(ours), velocity),
                             tuple(float(a + b) for a, b in zip(xyz, off)), jroll))
        extra = extras.get(name, Extras())
        return Link(name, pos, mass * k, com, tuple(k * v for v in inertia), joint, roll=roll,
                    geoms=extra.geoms, sites=extra.sites, children=tuple(kids))

    return make(root, None, (0.0, 0.0, 0.0), 0.0)

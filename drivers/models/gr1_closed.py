"""Fourier GR-1 (T1, T2) with the real closed-chain ankle, from the serial model's source.

`python -m pimd.drivers.models.gr1` rewrites config/models/gr1_t{1,2}_closed.xml along with the
serial models. The tree is gr1.build's; per ankle this adds what the serial model leaves out:

- two cranks on the shank, hinged about its +y axis at the geometry's pivots
  ({l,r}_ankle_{upper,lower}_motor), actuated by motors of the same names;
- two rods, each a spatial tendon from its crank tip to its point on the foot, held at its
  length by a tendon equality: a massless rod with ball ends (MuJoCo has no distance equality
  any more, and rod bodies would add spin freedoms and light links for no gain);
- ankle pitch and roll kept as joints but passive (no actuators): they follow the motors. They
  keep the serial model's armature: without it the light foot's accelerations at touchdown
  stretch the (soft-constraint) rods by ~1e-5 m, about 2e-4 rad of ankle roll.

Geometry and motor zero are those of pimd.drivers.gr1.ankle (motor zero = crank at its zero
offset; at zero pose each rod is vertical and, through the tendon's length offset, exactly its
length), so MuJoCo's passive ankle agrees with AnklePair.forward of its motor angles.
"""
from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np

from pimd.drivers.gr1.ankle import RODS, AnkleGeometry, AnklePair, motor_torque
from pimd.drivers.models.gr1 import Variant, build
from pimd.drivers.models.mjcf import ARMATURE, models_dir, to_mjcf

CRANK_MASS = 0.05  # kg each, taken out of the shank (the motors sit in it): leg mass unchanged
CRANK_RANGE_MARGIN = 0.05  # rad beyond the motor angles of the ankle's joint-limit box
# Near-hard rods: time constant 2 physics steps (the least MuJoCo allows), impedance 0.9999 (its
# maximum). Measured standing: rods within 2e-7 m; with MuJoCo's default softness 0.8 mm, 1e-2 rad.
ROD_SOLREF = (0.004, 1.0)
ROD_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)


def _num(v: float) -> str:
    s = f"{v:.10g}"  # geometry at sub-micrometre precision: the loop closure depends on it
    return "0" if s == "-0" else s


def _vec(vs) -> str:
    return " ".join(_num(float(v)) for v in vs)


def motor_effort(geometry: AnkleGeometry, pitch_effort: float, roll_effort: float) -> float:
    """Per-motor torque (N*m, rounded up to 0.5) with which each serial ankle effort is reachable
    alone at the zero pose: ankle torque = J^T motor torque, so a pure pitch torque P needs
    J^-T (P, 0) at the motors, a pure roll torque R needs J^-T (0, R)."""
    jac = AnklePair(geometry).jacobian(np.zeros((2, 2)))[0]
    need = max(float(np.max(np.abs(motor_torque(jac, np.array(t))))) for t in ((pitch_effort, 0.0), (0.0, roll_effort)))
    return math.ceil(need * 2.0 - 1e-9) / 2.0


def motor_range(geometry: AnkleGeometry) -> tuple[float, float]:
    """Crank joint range: the motor angles over the ankle's joint-limit box (both cranks, both
    sides), widened by a margin so that the ankle's own limits are the ones that stop it."""
    pair = AnklePair(geometry)
    (p0, p1), (r0, r1) = geometry.pitch_limits, geometry.roll_limits
    lo, hi = math.inf, -math.inf
    for pitch in np.linspace(p0, p1, 17):
        for roll in np.linspace(r0, r1, 17):
            m = pair.inverse(np.array([[pitch, roll], [pitch, roll]])).motors
            lo, hi = min(lo, float(m.min())), max(hi, float(m.max()))
    return (math.floor((lo - CRANK_RANGE_MARGIN) * 100) / 100, math.ceil((hi + CRANK_RANGE_MARGIN) * 100) / 100)


def _comments(v: Variant, geometry: AnkleGeometry, effort: float) -> tuple[str, ...]:
    return (
        f"Fourier GR-1 {v.name[-2:].upper()} with the closed-chain ankle: per ankle two cranks on the shank",
        "(*_ankle_upper_motor, *_ankle_lower_motor: actuated) and two rods (tendons held at their length by",
        "equality constraints) to the foot; ankle pitch and roll are passive. Geometry: pimd.drivers.gr1.ankle",
        f"{geometry.variant}. Ankle motors {_num(effort)} N*m: the least with which the serial ankle's pitch",
        "and roll efforts are each reachable through J^T at the zero pose. Cranks 0.05 kg each, out of the shank.",
        "Other efforts, ranges and masses as in the serial model; no self-collision.",
    )


def _find(root: ET.Element, tag: str, name: str) -> ET.Element:
    el = root.find(f".//{tag}[@name='{name}']")
    assert el is not None, f"serial model has no {tag} '{name}'"
    return el


def _add_ankle(root: ET.Element, p: str, side: str, geometry: AnkleGeometry, crank_range: tuple[float, float],
               tendons: ET.Element, equality: ET.Element) -> None:
    pts = geometry.points(side)  # type: ignore[arg-type]
    shank = _find(root, "body", f"{p}_shank_pitch")
    centre = np.array([float(x) for x in _find(root, "body", f"{p}_foot_pitch").get("pos", "").split()])  # in the shank
    foot = _find(root, "body", f"{p}_foot")
    tip = geometry.crank_tip_at_zero()
    # a 2 cm square bar along the crank, about its middle
    bar, thick = geometry.crank_length, 0.02
    axial, across = CRANK_MASS * thick**2 / 6.0, CRANK_MASS * (bar**2 + thick**2) / 12.0
    for rod in RODS:
        name = f"{p}_ankle_{rod}"
        pivot = pts[f"pivot_{rod}"] + centre
        crank = ET.SubElement(shank, "body", {"name": f"{name}_crank", "pos": _vec(pivot)})
        ET.SubElement(crank, "inertial", {"pos": _vec(tip / 2), "mass": _num(CRANK_MASS),
                                          "diaginertia": _vec((axial, across, across))})
        ET.SubElement(crank, "joint", {"name": f"{name}_motor", "axis": "0 1 0", "range": _vec(crank_range),
                                       "armature": _num(ARMATURE)})
        ET.SubElement(crank, "geom", {"type": "capsule", "size": "0.006", "fromto": _vec((0, 0, 0, *tip)),
                                      "contype": "0", "conaffinity": "0"})
        ET.SubElement(crank, "site", {"name": f"{name}_crank_tip", "pos": _vec(tip)})
        ET.SubElement(foot, "site", {"name": f"{name}_rod_end", "pos": _vec(pts[f"rod_end_{rod}"])})
        spatial = ET.SubElement(tendons, "spatial", {"name": f"{name}_rod", "width": "0.004"})
        ET.SubElement(spatial, "site", {"site": f"{name}_crank_tip"})
        ET.SubElement(spatial, "site", {"site": f"{name}_rod_end"})
        # The tendon equality holds length - length0 at polycoef[0]; length0 is the zero-pose gap,
        # computed here from the figures exactly as written (the table is rounded: ~1e-6 m off L).
        written = lambda v: np.array([float(_num(float(x))) for x in v])  # noqa: E731
        gap = float(np.linalg.norm(written(pivot) + written(tip) - (written(centre) + written(pts[f"rod_end_{rod}"]))))
        length = getattr(geometry, f"rod_length_{rod}")
        ET.SubElement(equality, "tendon", {"name": f"{name}_rod", "tendon1": f"{name}_rod",
                                           "polycoef": _vec((length - gap, 0, 0, 0, 0)),
                                           "solref": _vec(ROD_SOLREF), "solimp": _vec(ROD_SOLIMP)})


def to_closed_mjcf(v: Variant) -> str:
    geometry = AnkleGeometry.for_variant(v.name[-2:].upper())
    effort = motor_effort(geometry, v.ankle_pitch, v.ankle_roll)
    serial = build(v, shank_mass_removed=2 * CRANK_MASS)
    robot = dataclasses.replace(serial, name=f"{v.name}_closed", comments=_comments(v, geometry, effort))
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(to_mjcf(robot), parser=parser)
    actuator = root.find("actuator")
    assert actuator is not None
    tendons, equality = ET.Element("tendon"), ET.Element("equality")
    crank_range = motor_range(geometry)
    lim = _vec((-effort, effort))
    for p, side in (("l", "left"), ("r", "right")):
        _add_ankle(root, p, side, geometry, crank_range, tendons, equality)
        # the serial ankle motors make way for the crank motors, in the same slots
        for joint, rod in ((f"{p}_ankle_pitch", "upper"), (f"{p}_ankle_roll", "lower")):
            motor = _find(actuator, "motor", joint)
            motor.attrib = {"name": f"{p}_ankle_{rod}_motor", "joint": f"{p}_ankle_{rod}_motor",
                            "ctrlrange": lim, "forcerange": lim}
    at = list(root).index(actuator)
    root.insert(at, equality)
    root.insert(at, tendons)
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def write_closed(v: Variant) -> str:
    path = models_dir() / f"{v.name}_closed.xml"
    path.write_text(to_closed_mjcf(v))
    return str(path)

"""The models' geometry against the published figures (shared/facts/unitree-h1.md, fourier-gr1.md):
link offsets and lengths, soles, standing heights, link masses, the left/right mirror, and the
closed-chain ankle's crank and rod points. Kinematics only (no simulation): quick."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pimd.drivers.mujoco_world import bundled_model

MIRROR = np.diag([1.0, -1.0, 1.0])


def load(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(bundled_model(name)))


def body_pos(m: mujoco.MjModel, name: str) -> np.ndarray:
    return m.body(name).pos


def sole_box(m: mujoco.MjModel, geom: str) -> tuple[float, float, float, float]:
    """(heel x, toe x, width, bottom z) of a sole box in its foot body's frame."""
    g = m.geom(geom)
    assert m.geom_type[g.id] == mujoco.mjtGeom.mjGEOM_BOX and np.allclose(m.geom_quat[g.id], (1, 0, 0, 0))
    (x, _, z), (hx, hy, hz) = m.geom_pos[g.id], m.geom_size[g.id]
    return x - hx, x + hx, 2 * hy, z - hz


def base_height_at(m: mujoco.MjModel, base: str, soles: tuple[str, str], pose: dict[str, float]) -> float:
    """Base height above flat ground with both soles' lowest corners on it."""
    d = mujoco.MjData(m)
    for j, v in pose.items():
        d.qpos[m.joint(j).qposadr[0]] = v
    mujoco.mj_kinematics(m, d)
    lowest = min(
        float(np.min((d.geom_xpos[g] + (np.array([[sx, sy, -1] for sx in (-1, 1) for sy in (-1, 1)]) * m.geom_size[g])
                      @ d.geom_xmat[g].reshape(3, 3).T)[:, 2]))
        for g in (m.geom(s).id for s in soles))
    return float(d.xpos[m.body(base).id][2] - lowest)


def test_h1_links_and_feet_match_the_facts() -> None:
    m = load("h1")
    for s, side in ((1, "left"), (-1, "right")):
        assert np.allclose(body_pos(m, f"{side}_hip_yaw_link"), (0, s * 0.0875, -0.1742))
        assert np.allclose(body_pos(m, f"{side}_hip_roll_link"), (0.039468, 0, 0))
        assert np.allclose(body_pos(m, f"{side}_hip_pitch_link"), (0, s * 0.11536, 0))
        assert np.allclose(body_pos(m, f"{side}_knee_link"), (0, 0, -0.4))
        assert np.allclose(body_pos(m, f"{side}_ankle_link"), (0, 0, -0.4))
        assert np.allclose(body_pos(m, f"{side}_shoulder_pitch_link"), (0.0055, s * 0.15535, 0.42999))
        assert np.allclose(body_pos(m, f"{side}_shoulder_roll_link"), (-0.0055, s * 0.0565, -0.0165))
        assert np.allclose(body_pos(m, f"{side}_shoulder_yaw_link"), (0, 0, -0.1343))
        assert np.allclose(body_pos(m, f"{side}_elbow_link"), (0.0185, 0, -0.198))
        # shoulder pitch axes rolled +-0.43633 rad about x; the roll link undoes it
        tilt = m.body(f"{side}_shoulder_pitch_link").quat
        assert np.allclose(tilt, (math.cos(0.43633 / 2), s * math.sin(0.43633 / 2), 0, 0), atol=1e-6)
        heel, toe, width, bottom = sole_box(m, f"{side}_sole")
        assert (heel, toe, width, bottom) == pytest.approx((-0.10, 0.20, 0.08, -0.07))  # the ankle mesh's envelope
        assert m.body(f"{side}_ankle_link").mass[0] == pytest.approx(0.552448)
    assert np.allclose(body_pos(m, "torso_link"), 0)  # waist yaw at the pelvis origin
    # straight legs: about 1.05 m (facts); 0.1742 + 0.4 + 0.4 + 0.07 by the figures
    assert base_height_at(m, "pelvis", ("left_sole", "right_sole"), {}) == pytest.approx(1.0442, abs=1e-4)


# facts: knee lateral offset (T2: and the ankle's), hip roll joint x, ankle centres apart at zero pose
GR1_FACTS = {"gr1_t1": (-0.0213, 0.0, -0.0025, 0.212), "gr1_t2": (-0.019512, -0.00125, -0.031635, 0.2128)}


@pytest.mark.parametrize("name", ["gr1_t1", "gr1_t2"])
def test_gr1_links_and_feet_match_the_facts(name: str) -> None:
    m = load(name)
    knee, ankle, hip_x, apart = GR1_FACTS[name]
    for s, p in ((1, "l"), (-1, "r")):
        assert np.allclose(body_pos(m, f"{p}_thigh_roll"), (hip_x, s * 0.105, -0.0276))
        assert body_pos(m, f"{p}_shank_pitch")[1] == pytest.approx(s * knee, abs=3e-4)  # T2's right is 0.25 mm off
        assert body_pos(m, f"{p}_shank_pitch")[2] == pytest.approx(-0.36)
        assert np.allclose(body_pos(m, f"{p}_foot_pitch"), (0, s * ankle, -0.34))
        heel, toe, width, bottom = sole_box(m, f"{p}_sole")
        assert toe - heel == pytest.approx(0.24) and width == pytest.approx(0.08)
        assert (heel + toe) / 2 == pytest.approx(0.05) and bottom == pytest.approx(-0.055)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    assert d.xpos[m.body("l_foot").id][1] - d.xpos[m.body("r_foot").id][1] == pytest.approx(apart, abs=5e-4)
    default = {f"{p}_{j}": v for p in "lr" for j, v in (("hip_pitch", -0.2618), ("knee_pitch", 0.5236),
                                                       ("ankle_pitch", -0.28))}
    assert 0.85 <= base_height_at(m, "base", ("l_sole", "r_sole"), default) <= 0.95


@pytest.mark.parametrize("name,left,right", [("h1", "left_", "right_"), ("gr1_t1", "l_", "r_"), ("gr1_t2", "l_", "r_")])
def test_left_right_mirror(name: str, left: str, right: str) -> None:
    """Any left pose and its mirror (roll and yaw negated) put the twin bodies at mirrored poses (to
    0.5 mm on T2: Fourier's T2 URDF has the right knee 0.25 mm further out than the left)."""
    m = load(name)
    atol = 5e-4 if name == "gr1_t2" else 1e-12
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    lefts = [j for j in range(m.njnt) if m.joint(j).name.startswith(left)]
    for _ in range(5):
        for j in lefts:
            jn = m.joint(j).name
            twin = m.joint(right + jn[len(left):]).id
            sign = -1.0 if ("roll" in jn or "yaw" in jn) else 1.0
            q = rng.uniform(*m.jnt_range[j])
            lo, hi = m.jnt_range[twin]
            assert lo - 1e-9 <= sign * q <= hi + 1e-9, jn
            d.qpos[m.jnt_qposadr[j]], d.qpos[m.jnt_qposadr[twin]] = q, sign * q
        mujoco.mj_kinematics(m, d)
        for b in range(m.nbody):
            bn = m.body(b).name
            if bn.startswith(left):
                t = m.body(right + bn[len(left):]).id
                assert np.allclose(MIRROR @ (d.xpos[b] - d.xpos[1]), d.xpos[t] - d.xpos[1], atol=atol), bn
                assert np.allclose(MIRROR @ d.xmat[b].reshape(3, 3) @ MIRROR, d.xmat[t].reshape(3, 3), atol=1e-12), bn


# facts "Parallel ankle", left leg, ankle-centred frame, mm: pivots (upper, lower), rod ends, crank, rods, offset
ANKLE_FACTS = {
    "gr1_t1_closed": (((0, 13.5, 260), (0, -13.5, 205)), ((-48.6, 13.5, 11.75), (-48.6, -13.5, 11.75)), 50, (260, 205),
                      13.592),
    "gr1_t2_closed": (((0, 25, 260), (0, -25, 205)), ((-53.95, 25, 10.68), (-53.95, -25, 10.68)), 55, (260, 205), 11.2),
}


@pytest.mark.parametrize("name", ANKLE_FACTS)
def test_closed_ankle_geometry_matches_the_facts(name: str) -> None:
    m = load(name)
    pivots, ends, crank, rods, offset = ANKLE_FACTS[name]
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for s, p in ((1, "l"), (-1, "r")):
        for i, rod in enumerate(("upper", "lower")):
            pivot = np.array(pivots[i], float) / 1000 * (1, s, 1) + body_pos(m, f"{p}_foot_pitch")  # from the ankle centre
            assert np.allclose(body_pos(m, f"{p}_ankle_{rod}_crank"), pivot, atol=1e-9), (p, rod)
            assert np.allclose(m.jnt_axis[m.joint(f"{p}_ankle_{rod}_motor").id], (0, 1, 0))
            tip = crank / 1000 * np.array([-math.cos(math.radians(offset)), 0, math.sin(math.radians(offset))])
            assert np.allclose(m.site(f"{p}_ankle_{rod}_crank_tip").pos, tip, atol=1e-6), (p, rod)
            assert np.allclose(m.site(f"{p}_ankle_{rod}_rod_end").pos, np.array(ends[i]) / 1000 * (1, s, 1)), (p, rod)
            # zero pose: the rod is vertical and its length (to the table's 0.01 mm rounding), and the
            # tendon equality holds it at that length
            a = d.site_xpos[m.site(f"{p}_ankle_{rod}_crank_tip").id]
            b = d.site_xpos[m.site(f"{p}_ankle_{rod}_rod_end").id]
            assert np.allclose(a[:2], b[:2], atol=1e-5) and a[2] - b[2] == pytest.approx(rods[i] / 1000, abs=1e-5)
            eq = m.equality(f"{p}_ankle_{rod}_rod")
            tendon = m.eq_obj1id[eq.id]
            assert m.tendon_length0[tendon] + m.eq_data[eq.id, 0] == pytest.approx(rods[i] / 1000, abs=1e-9)
    # the ankle motors take the serial ankle's actuator slots: 4/10 upper, 5/11 lower
    names = [m.actuator(i).name for i in range(m.nu)]
    assert names[4:6] == ["l_ankle_upper_motor", "l_ankle_lower_motor"]
    assert names[10:12] == ["r_ankle_upper_motor", "r_ankle_lower_motor"]
    driven = {m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)}
    assert not driven & {f"{p}_ankle_{j}" for p in "lr" for j in ("pitch", "roll")}  # passive ankle joints

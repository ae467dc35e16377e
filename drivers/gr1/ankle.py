"""GR-1 parallel ankle: joint space (pitch, roll) <-> motor space (upper, lower crank angles).

Each ankle is a closed chain, modelled in Pinocchio as a kinematic tree closed by two distance
constraints. The shank is the model's universe (origin at the ankle centre, x forward, y left,
z up). The foot hangs from it through ankle pitch (about y) then roll (about x); two cranks turn
about the shank's +y axis; a rod of fixed length joins each crank tip to a point on the foot.
Per rod the loop closes when |p_foot(pitch, roll) - p_tip(theta)| = rod length.

- inverse: Pinocchio places the foot's rod ends; each crank angle then follows in closed form
  (one rod, one motor: a*cos(theta) + b*sin(theta) = c).
- forward: Newton on the loop closure in (pitch, roll) until the closed-form motor angles of
  the pose match the given ones, with J from Pinocchio's joint Jacobians, warm-started from
  the last solution with a second-order predictor, so a 50 Hz tick usually costs a single
  kinematics pass.
- Jacobian (returned by both): motor rates = J @ ankle rates, J = -(dg/dtheta)^-1 dg/d(pitch,
  roll); torques map through J^T (virtual work).

The workspace is the ankle joint-limit box, checked at construction to lie inside the
mechanism's reach (rods never collinear with their cranks, no forward singularity). Targets
outside it are clamped to the nearest reachable pose and flagged, never raised: these calls run
inside the control tick. Motor angle zero is the crank at its zero offset, where at zero pose
each rod is vertical and exactly its length (the tables are rounded: zero pose maps to motor
angles within about 1e-4 rad of zero).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import pinocchio as pin

from pimd.errors import ConfigError

Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")
RODS = ("upper", "lower")  # upper = long rod, lateral; motor index 4/10 upper, 5/11 lower

_STEP_TOL = 5e-5  # rad: Newton stops after a step this small; error after it <= C s^2, C < 1 here: ~2e-9
_MAX_NEWTON = 30
_CLAMP_TOL = 1e-7  # rad of motor angle: a closure error above this means the target was unreachable
_MIN_TRANSMISSION = 0.02  # |cos| margin from a rod collinear with its crank (inverse singularity)
_MIN_DET = 0.05  # |det J| floor over the workspace (forward singularity)
_GRID = 13  # workspace check: points per axis

# Left leg, millimetres / degrees (facts: fourier-gr1.md, "Parallel ankle"). The joint limits
# (AnkleGeometry defaults) are the facts' T1/T2 ones, assumed for T3 too.
_VARIANTS_MM = {
    "T1": dict(pivots=((0.0, 13.5, 260.0), (0.0, -13.5, 205.0)),
               rod_ends=((-48.6, 13.5, 11.75), (-48.6, -13.5, 11.75)),
               crank=50.0, rods=(260.0, 205.0), offset_deg=13.592),
    "T2": dict(pivots=((0.0, 25.0, 260.0), (0.0, -25.0, 205.0)),
               rod_ends=((-53.95, 25.0, 10.68), (-53.95, -25.0, 10.68)),
               crank=55.0, rods=(260.0, 205.0), offset_deg=11.2),
    "T3": dict(pivots=((0.0, 27.0, 284.0), (0.0, -27.0, 218.0)),
               rod_ends=((-50.22, 27.0, 13.48), (-50.22, -27.0, 13.48)),
               crank=52.0, rods=(284.0, 218.0), offset_deg=15.022),
}

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class AnkleGeometry:
    """One ankle's mechanism in the left leg's ankle-centred frame, metres and radians.
    The right leg is the mirror image in y."""

    variant: str
    crank_pivot_upper: Vec3
    crank_pivot_lower: Vec3
    rod_end_upper: Vec3  # on the foot
    rod_end_lower: Vec3
    crank_length: float
    rod_length_upper: float
    rod_length_lower: float
    crank_zero_offset: float  # crank tip at zero motor angle: pivot + crank*(-cos off, 0, sin off)
    pitch_limits: tuple[float, float] = (-1.05, 0.52)
    roll_limits: tuple[float, float] = (-0.44, 0.44)

    @classmethod
    def for_variant(cls, name: str) -> "AnkleGeometry":
        t = _VARIANTS_MM.get(name)
        if t is None:
            raise ConfigError(f"GR-1 ankle: unknown variant '{name}' (known: {', '.join(_VARIANTS_MM)})")
        mm = lambda p: tuple(v / 1000.0 for v in p)  # noqa: E731
        return cls(variant=name, crank_pivot_upper=mm(t["pivots"][0]), crank_pivot_lower=mm(t["pivots"][1]),
                   rod_end_upper=mm(t["rod_ends"][0]), rod_end_lower=mm(t["rod_ends"][1]),
                   crank_length=t["crank"] / 1000.0, rod_length_upper=t["rods"][0] / 1000.0,
                   rod_length_lower=t["rods"][1] / 1000.0, crank_zero_offset=math.radians(t["offset_deg"]))

    def validate(self, where: str, path: str = "") -> None:
        def fail(field: str, msg: str) -> ConfigError:
            return ConfigError(f"{where}: field '{path + '.' if path else ''}{field}': {msg}")

        for field in ("crank_length", "rod_length_upper", "rod_length_lower"):
            v = getattr(self, field)
            if not (math.isfinite(v) and v > 0):
                raise fail(field, f"must be a positive length in metres, got {v!r}")
        for field in ("pitch_limits", "roll_limits"):
            lo, hi = getattr(self, field)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < 0.0 < hi):
                raise fail(field, f"must be (lower, upper) around 0, got {(lo, hi)!r}")
        # Motor zero is defined by the zero pose: there each rod must be exactly its length.
        for rod in RODS:
            tip = np.add(getattr(self, f"crank_pivot_{rod}"), self.crank_tip_at_zero())
            gap = float(np.linalg.norm(tip - np.asarray(getattr(self, f"rod_end_{rod}"))))
            length = getattr(self, f"rod_length_{rod}")
            if abs(gap - length) > 5e-4:
                raise fail(f"rod_length_{rod}", f"{length!r} m, but at zero pose the crank tip is {gap:.5f} m "
                           "from the rod end (motor zero must be the zero pose)")

    def crank_tip_at_zero(self) -> np.ndarray:
        off = self.crank_zero_offset
        return self.crank_length * np.array([-math.cos(off), 0.0, math.sin(off)])

    def points(self, side: Side) -> dict[str, np.ndarray]:
        """pivot_/rod_end_ + upper/lower for one side (the right leg mirrored in y)."""
        if side not in SIDES:
            raise ConfigError(f"GR-1 ankle: side must be 'left' or 'right', got {side!r}")
        mirror = np.array([1.0, 1.0 if side == "left" else -1.0, 1.0])
        out = {}
        for rod in RODS:
            out[f"pivot_{rod}"] = mirror * np.asarray(getattr(self, f"crank_pivot_{rod}"))
            out[f"rod_end_{rod}"] = mirror * np.asarray(getattr(self, f"rod_end_{rod}"))
        return out


class AnkleSolution(NamedTuple):
    """One ankle: the pose and motor angles that go together (rad), and whether the target
    was outside the workspace and moved to the nearest reachable pose."""

    pitch: float
    roll: float
    upper: float
    lower: float
    clamped: bool
    # (2, 2): (upper, lower) rates = J @ (pitch, roll) rates; inverse: at the pose, forward: at
    # the last Newton iterate (within the solve's 5e-5 rad step of the pose)
    jacobian: np.ndarray


class AnklePairSolution(NamedTuple):
    """Both ankles; rows are (left, right)."""

    pose: np.ndarray  # (2, 2): pitch, roll
    motors: np.ndarray  # (2, 2): upper, lower
    clamped: np.ndarray  # (2,) bool
    jacobian: np.ndarray  # (2, 2, 2)


def _solve2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched 2x2 solve a @ x = b (explicit: far cheaper than np.linalg for tiny batches)."""
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    x0 = (a[..., 1, 1] * b[..., 0] - a[..., 0, 1] * b[..., 1]) / det
    x1 = (a[..., 0, 0] * b[..., 1] - a[..., 1, 0] * b[..., 0]) / det
    return np.stack((x0, x1), axis=-1)


def motor_rates(jacobian: np.ndarray, ankle_rates: np.ndarray) -> np.ndarray:
    """(upper, lower) rates from (pitch, roll) rates; batched over leading axes."""
    return np.einsum("...ij,...j->...i", jacobian, ankle_rates)


def ankle_rates(jacobian: np.ndarray, motor_rates: np.ndarray) -> np.ndarray:
    return _solve2(np.asarray(jacobian), np.asarray(motor_rates, dtype=float))


def ankle_torque(jacobian: np.ndarray, motor_torque: np.ndarray) -> np.ndarray:
    """(pitch, roll) torques = J^T (upper, lower) torques (equal virtual work)."""
    return np.einsum("...ji,...j->...i", jacobian, motor_torque)


def motor_torque(jacobian: np.ndarray, ankle_torque: np.ndarray) -> np.ndarray:
    """Motor torques that produce the given ankle torques: J^-T tau_ankle."""
    return _solve2(np.swapaxes(np.asarray(jacobian), -1, -2), np.asarray(ankle_torque, dtype=float))


class _Rod(NamedTuple):
    """Where one rod's closure reads the model: a live reference into data.oMf for its end on
    the foot, the q/v columns it depends on, and its crank geometry read back from the model."""

    foot: pin.SE3  # rod end on the foot
    pitch_col: int
    roll_col: int
    crank_col: int
    pivot: tuple[float, float, float]  # crank axis point, shank frame
    tip_x: float  # crank tip at zero motor angle, crank frame (y = 0)
    tip_z: float
    closure_const: float  # |tip|^2 - L^2


Jac = tuple[float, float, float, float]  # row-major 2x2: (upper, lower) rates = J @ (pitch, roll) rates


def _along(col: list[float], ux: float, uy: float, uz: float, x: float, y: float, z: float) -> float:
    """u . (v + w x p): rate of point p along unit vector u, for a world-frame joint column (v, w)."""
    vx, vy, vz, wx, wy, wz = col
    return ux * (vx + wy * z - wz * y) + uy * (vy + wz * x - wx * z) + uz * (vz + wx * y - wy * x)


def _inverse2(m: Jac) -> Jac:
    a, b, c, d = m
    det = a * d - b * c
    return d / det, -b / det, -c / det, a / det


class _WarmStart:
    """One ankle's last forward solution, and a second-order guess for the next one: along a
    smooth motion dx = (M + alpha/2 (M - M_prev)) dtheta, M = J^-1, with alpha the share of
    dtheta along the previous step (the only direction in which M's change is known). At 50 Hz
    the guess is typically within 1e-5 rad, so one Newton step suffices."""

    __slots__ = ("x", "theta", "m", "m_prev", "step_prev")

    def __init__(self, x: list[float], theta: list[float], jac: Jac):
        self.x, self.theta = list(x), list(theta)
        self.m = self.m_prev = _inverse2(jac)
        self.step_prev = (0.0, 0.0)

    def predict(self, theta: list[float]) -> list[float]:
        d0, d1 = theta[0] - self.theta[0], theta[1] - self.theta[1]
        p0, p1 = self.step_prev
        norm = p0 * p0 + p1 * p1
        alpha = min(2.0, max(-2.0, (d0 * p0 + d1 * p1) / norm)) if norm > 1e-24 else 0.0
        (m00, m01, m10, m11), (n00, n01, n10, n11) = self.m, self.m_prev
        k = 0.5 * alpha
        x0 = self.x[0] + (m00 + k * (m00 - n00)) * d0 + (m01 + k * (m01 - n01)) * d1
        x1 = self.x[1] + (m10 + k * (m10 - n10)) * d0 + (m11 + k * (m11 - n11)) * d1
        return [x0, x1] if math.isfinite(x0) and math.isfinite(x1) else list(self.x)

    def update(self, x: list[float], theta: list[float], jac: Jac, smooth: bool) -> None:
        m = _inverse2(jac)
        self.step_prev = (theta[0] - self.theta[0], theta[1] - self.theta[1]) if smooth else (0.0, 0.0)
        self.m_prev = self.m if smooth else m
        self.x, self.theta, self.m = x, theta, m


class _ChainSet:
    """k ankles of one geometry in one Pinocchio model, solved together: one kinematics pass
    serves all of them. Arrays are (k, 2) rows of (pitch, roll) or (upper, lower). The per-rod
    arithmetic is on Python floats: for a handful of numbers that is several times cheaper
    than numpy's per-call overhead."""

    def __init__(self, geometry: AnkleGeometry, sides: tuple[Side, ...]):
        geometry.validate(f"GR-1 ankle {geometry.variant}")
        self.geometry = geometry
        self.sides = sides
        self.k = len(sides)
        model = pin.Model()
        model.name = f"gr1_ankle_{geometry.variant}"
        tip0 = pin.SE3(np.eye(3), geometry.crank_tip_at_zero())
        placements = []
        for side in sides:
            pts = geometry.points(side)
            jp = model.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), f"{side}_ankle_pitch")
            jr = model.addJoint(jp, pin.JointModelRX(), pin.SE3.Identity(), f"{side}_ankle_roll")
            for rod in RODS:
                jc = model.addJoint(0, pin.JointModelRY(), pin.SE3(np.eye(3), pts[f"pivot_{rod}"]), f"{side}_crank_{rod}")
                tip = model.addFrame(pin.Frame(f"{side}_crank_{rod}_tip", jc, tip0, pin.FrameType.OP_FRAME))
                foot = model.addFrame(pin.Frame(f"{side}_foot_{rod}_rod_end", jr,
                                                pin.SE3(np.eye(3), pts[f"rod_end_{rod}"]), pin.FrameType.OP_FRAME))
                placements.append((foot, tip, jp, jr, jc, getattr(geometry, f"rod_length_{rod}")))
        self.model = model
        self._data = model.createData()
        self._q = [0.0] * model.nq
        rods = []
        for foot, tip, jp, jr, jc, length in placements:
            t = model.frames[tip].placement.translation
            # data.oMf[i] is a reference into the data: it follows every kinematics pass.
            rods.append(_Rod(self._data.oMf[foot], model.joints[jp].idx_q, model.joints[jr].idx_q,
                             model.joints[jc].idx_q, tuple(model.jointPlacements[jc].translation.tolist()),
                             float(t[0]), float(t[2]), float(t @ t) - length**2))
        self._rods = rods
        self._lo = (geometry.pitch_limits[0], geometry.roll_limits[0])
        self._hi = (geometry.pitch_limits[1], geometry.roll_limits[1])
        self._check_workspace()
        zero = [[0.0, 0.0] for _ in sides]
        theta0, _, jac0 = self._at_pose(zero)
        self._warm = [_WarmStart(zero[a], theta0[a], jac0[a]) for a in range(self.k)]

    def _at_pose(self, x: list[list[float]]) -> tuple[list[list[float]], float, list[Jac]]:
        """From one kinematics pass at poses x: the crank angles that close each rod (on the
        assembly branch through zero), the worst rod's |cos| transmission figure (1 = rod
        collinear with its crank: no solution beyond), and J per ankle."""
        q = self._q
        for a, (pitch, roll) in enumerate(x):
            q[self._rods[2 * a].pitch_col] = pitch
            q[self._rods[2 * a].roll_col] = roll
        m, d = self.model, self._data
        pin.computeJointJacobians(m, d, np.array(q))
        pin.updateFramePlacements(m, d)
        # World-frame joint columns (v, w). A crank's column does not depend on its own angle
        # (its axis is fixed in the shank), so the stale crank angles in q do not matter.
        cols = d.J.T.tolist()
        theta, worst, rows = [], 0.0, []
        for foot, pc, rc, cc, (ox, oy, oz), tx, tz, const in self._rods:
            px, py, pz = foot.translation.tolist()
            dx, dy, dz = px - ox, py - oy, pz - oz
            # Tip at angle t: pivot + Ry(t) t0, so d . Ry(t) t0 = (|d|^2 + |t0|^2 - L^2) / 2,
            # i.e. a cos t + b sin t = c.
            a = dx * tx + dz * tz
            b = dx * tz - dz * tx
            ratio = 0.5 * (dx * dx + dy * dy + dz * dz + const) / math.hypot(a, b)
            if abs(ratio) > worst:
                worst = abs(ratio)
            t = math.remainder(math.atan2(b, a) + math.acos(min(1.0, max(-1.0, ratio))), 2 * math.pi)
            theta.append(t)
            # Closure g = |p_foot - p_tip| - L; J row = -(dg/dx) / (dg/dtheta), the rates taken
            # along the rod's unit vector u.
            ct, st = math.cos(t), math.sin(t)
            bx, by, bz = ox + tx * ct + tz * st, oy, oz - tx * st + tz * ct
            ux, uy, uz = px - bx, py - by, pz - bz
            n = math.sqrt(ux * ux + uy * uy + uz * uz)
            ux, uy, uz = ux / n, uy / n, uz / n
            g_theta = -_along(cols[cc], ux, uy, uz, bx, by, bz)
            rows.append((-_along(cols[pc], ux, uy, uz, px, py, pz) / g_theta,
                         -_along(cols[rc], ux, uy, uz, px, py, pz) / g_theta))
        k = self.k
        return ([theta[2 * a:2 * a + 2] for a in range(k)], worst,
                [rows[2 * a] + rows[2 * a + 1] for a in range(k)])

    # -- operations ---------------------------------------------------------------------------

    def inverse(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x, bad = _finite_rows(x, self.k)
        xc = [self._clip(p) for p in x]
        theta, _, jac = self._at_pose(xc)
        clamped = [b or xc[a] != x[a] for a, b in enumerate(bad)]
        return self._arrays(xc, theta, clamped, jac)

    def jacobian(self, x) -> np.ndarray:
        x = [self._clip(p) for p in _finite_rows(x, self.k)[0]]
        return np.array(self._at_pose(x)[2]).reshape(self.k, 2, 2)

    def forward(self, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Newton on the loop closure in motor space: find x with theta(x) = theta, where
        theta(x) closes each rod on the assembly branch through zero, so a solution on the
        other branch (a crank flipped through its rod) can never be taken for a pose. When
        theta is out of reach the iteration settles on the workspace pose whose motor angles
        are nearest (least squares) to it."""
        target, bad = _finite_rows(theta, self.k)
        x = [self._clip(w.predict(th)) for w, th in zip(self._warm, target)]
        converged = unreached = [False] * self.k
        # A step cut short by the workspace bound is checked at the next pass: with a large
        # remaining error the linear model can overrate it (the iterate then zigzags along the
        # bound), so it is halved until the error falls by a fair share of what was predicted.
        trial: list[tuple | None] = [None] * self.k
        for _ in range(_MAX_NEWTON):
            at_x, _, jac = self._at_pose(x)
            converged, unreached = [], []
            for a in range(self.k):
                xa, j = x[a], jac[a]
                e0, e1 = at_x[a][0] - target[a][0], at_x[a][1] - target[a][1]
                cost = e0 * e0 + e1 * e1
                if trial[a] is not None:
                    x_from, cost_from, predicted, (s0, s1) = trial[a]
                    if cost_from - cost < 0.25 * (cost_from - predicted):
                        s0, s1 = 0.5 * s0, 0.5 * s1
                        x[a] = [x_from[0] + s0, x_from[1] + s1]
                        # the linear model is quadratic in the step: its predicted drop scales by 3/4
                        trial[a] = (x_from, cost_from, cost_from - 0.75 * (cost_from - predicted), (s0, s1))
                        unreached.append(True)
                        converged.append(abs(s0) < _STEP_TOL and abs(s1) < _STEP_TOL)
                        continue
                    trial[a] = None
                m00, m01, m10, m11 = _inverse2(j)
                nx = [xa[0] - m00 * e0 - m01 * e1, xa[1] - m10 * e0 - m11 * e1]
                boxed = not self._inside(nx)
                if boxed:
                    nx = _boxed_least_squares_step(xa, (e0, e1), j, self._lo, self._hi)
                s0, s1 = nx[0] - xa[0], nx[1] - xa[1]
                # Motor-angle error left after the step (linearised): unreachable if not ~0.
                r0 = e0 + j[0] * s0 + j[1] * s1
                r1 = e1 + j[2] * s0 + j[3] * s1
                if boxed:
                    trial[a] = (xa, cost, r0 * r0 + r1 * r1, (s0, s1))
                unreached.append(not (abs(r0) <= _CLAMP_TOL and abs(r1) <= _CLAMP_TOL))
                converged.append(abs(s0) < _STEP_TOL and abs(s1) < _STEP_TOL)
                x[a] = nx
            if all(converged):
                break
        clamped = [bad[a] or unreached[a] or not converged[a] for a in range(self.k)]
        theta = target
        if any(clamped):
            # Report the motor angles (and J) the clamped pose really has.
            reachable, _, at_pose = self._at_pose(x)
            theta = [reachable[a] if clamped[a] else target[a] for a in range(self.k)]
            jac = [at_pose[a] if clamped[a] else jac[a] for a in range(self.k)]
        for a, w in enumerate(self._warm):
            w.update(x[a], theta[a], jac[a], smooth=not clamped[a])
        return self._arrays(x, theta, clamped, jac)

    # -- helpers -------------------------------------------------------------------------------

    def _arrays(self, x, theta, clamped, jac) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        k = self.k
        flat = np.array([v for row in x for v in row] + [v for row in theta for v in row] + [v for j in jac for v in j])
        return flat[:2 * k].reshape(k, 2), flat[2 * k:4 * k].reshape(k, 2), np.array(clamped), flat[4 * k:].reshape(k, 2, 2)

    def _clip(self, p: list[float]) -> list[float]:
        return [min(max(p[0], self._lo[0]), self._hi[0]), min(max(p[1], self._lo[1]), self._hi[1])]

    def _inside(self, p: list[float]) -> bool:
        return self._lo[0] <= p[0] <= self._hi[0] and self._lo[1] <= p[1] <= self._hi[1]  # False for NaN

    def _check_workspace(self) -> None:
        """The whole joint-limit box must be reachable and free of singularities, so that
        clamping into the box is all a target ever needs."""
        where = f"GR-1 ankle {self.geometry.variant}"
        sign0: list[float | None] = [None] * self.k  # the mirror image flips det J's sign
        for pitch in np.linspace(self._lo[0], self._hi[0], _GRID).tolist():
            for roll in np.linspace(self._lo[1], self._hi[1], _GRID).tolist():
                _, transmission, jac = self._at_pose([[pitch, roll] for _ in range(self.k)])
                if transmission > 1.0 - _MIN_TRANSMISSION:
                    raise ConfigError(f"{where}: pose pitch={pitch:.3f} roll={roll:.3f} inside the joint limits "
                                      "is out of the mechanism's reach (a rod ends collinear with its crank)")
                for a, (j00, j01, j10, j11) in enumerate(jac):
                    det = j00 * j11 - j01 * j10
                    if sign0[a] is None:
                        sign0[a] = math.copysign(1.0, det)
                    if abs(det) < _MIN_DET or math.copysign(1.0, det) != sign0[a]:
                        raise ConfigError(f"{where}: pose pitch={pitch:.3f} roll={roll:.3f} inside the joint limits "
                                          f"is near a singularity of the mechanism (det J = {det:.3f})")


def _finite_rows(values, k: int) -> tuple[list[list[float]], list[bool]]:
    """(k, 2) as lists of floats with non-finite entries set to 0, and which rows had any."""
    rows = np.asarray(values, dtype=float).reshape(k, 2).tolist()
    bad = [not (math.isfinite(r[0]) and math.isfinite(r[1])) for r in rows]
    if any(bad):
        rows = [[v if math.isfinite(v) else 0.0 for v in r] for r in rows]
    return rows, bad


def _boxed_least_squares_step(x: list[float], e: tuple[float, float], j: Jac,
                              lo: tuple[float, float], hi: tuple[float, float]) -> list[float]:
    """Minimise |e + J dx|^2 over x + dx in the box, when the plain Newton step leaves the
    workspace. Convex in 2-D, so the minimum lies on one of the four edges, each a clipped
    1-D least squares."""
    cols = ((j[0], j[2]), (j[1], j[3]))  # d(theta)/dpitch, d(theta)/droll
    best, best_cost = list(x), math.inf
    for fixed in (0, 1):
        free = 1 - fixed
        cf, cv = cols[fixed], cols[free]
        denom = cv[0] * cv[0] + cv[1] * cv[1]
        for bound in (lo[fixed], hi[fixed]):
            r0 = [e[i] + cf[i] * (bound - x[fixed]) for i in (0, 1)]
            step = -(cv[0] * r0[0] + cv[1] * r0[1]) / denom if denom > 1e-18 else 0.0
            value = min(max(x[free] + step, lo[free]), hi[free])
            r = [r0[i] + cv[i] * (value - x[free]) for i in (0, 1)]
            cost = r[0] * r[0] + r[1] * r[1]
            if cost < best_cost:
                best, best_cost = [0.0, 0.0], cost
                best[fixed], best[free] = bound, value
    return best


class ParallelAnkle:
    """One ankle (left or right) of a GR-1 variant. Stateful only in the forward warm start."""

    def __init__(self, geometry: AnkleGeometry, side: Side):
        self.geometry = geometry
        self.side = side
        self._chain = _ChainSet(geometry, (side,))

    @property
    def model(self) -> pin.Model:
        return self._chain.model

    def inverse(self, pitch: float, roll: float) -> AnkleSolution:
        """Motor angles for a pose; a pose outside the joint-limit box is clamped into it."""
        return self._one(self._chain.inverse((pitch, roll)))

    def forward(self, upper: float, lower: float) -> AnkleSolution:
        """Pose for motor angles (loop closure by Newton, warm-started from the last call).
        Unreachable motor angles give the workspace pose whose motor angles are nearest
        (least squares), flagged, with the motor angles that pose really has."""
        return self._one(self._chain.forward((upper, lower)))

    def jacobian(self, pitch: float, roll: float) -> np.ndarray:
        """(2, 2) J at a pose (clamped into the workspace): motor rates = J @ (pitch, roll) rates."""
        return self._chain.jacobian((pitch, roll))[0]

    @staticmethod
    def _one(out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> AnkleSolution:
        x, theta, clamped, jac = out
        return AnkleSolution(float(x[0, 0]), float(x[0, 1]), float(theta[0, 0]), float(theta[0, 1]),
                             bool(clamped[0]), jac[0])


class AnklePair:
    """Both ankles in one model: one kinematics pass per call serves left and right."""

    def __init__(self, geometry: AnkleGeometry):
        self.geometry = geometry
        self._chain = _ChainSet(geometry, SIDES)

    @property
    def model(self) -> pin.Model:
        return self._chain.model

    def inverse(self, pose) -> AnklePairSolution:
        """pose (2, 2): rows (left, right), columns (pitch, roll)."""
        return AnklePairSolution(*self._chain.inverse(pose))

    def forward(self, motors) -> AnklePairSolution:
        """motors (2, 2): rows (left, right), columns (upper, lower)."""
        return AnklePairSolution(*self._chain.forward(motors))

    def jacobian(self, pose) -> np.ndarray:
        """(2, 2, 2): J per side at the poses (clamped into the workspace)."""
        return self._chain.jacobian(pose)

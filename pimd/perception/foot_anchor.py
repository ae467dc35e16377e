"""Drift compensation on the feet: a foot that stands on the ground has its sole at the
map's height there. The base pose from LiDAR odometry drifts (KISS-ICP: mostly z) while the
ground under the robot was last seen a metre or more ahead (the sensor's blind zone), so the
map under the feet and the base estimate disagree by the drift accumulated since. The sole
height from the base estimate and the forward kinematics of the measured joints, against the
map under the sole, measures that disagreement; low-passed, it corrects the base z that the
heights are sampled against (the policy needs terrain relative to the base, and the feet tie
the base to the terrain directly).

Which foot stands is not measured here: a foot counts when its residual is within `gate_m`
of the current offset (a swing foot is higher than that, or over a cell the map has no
confident height for)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pimd.perception.elevation_map import ElevationMap
from pimd.perception.map_kernels import confident_median


@dataclass(frozen=True)
class FootAnchorConfig:
    enabled: bool = True
    half_extent_m: tuple[float, float] = (0.06, 0.03)  # the map cells read around a sole's centre (x, y, map axes)
    min_cells: int = 4  # confident cells needed under a sole
    cell_variance: float = 0.004  # confident cells (the map's max_variance is 0.01)
    gate_m: float = 0.05  # |residual - offset| of a standing foot
    gain: float = 0.3  # per map update (10 Hz): a time constant of about 0.3 s
    max_offset_m: float = 0.3


class FootAnchor:
    """`update(map, p_mb, r_mb, soles_b)` per map update; `offset_m` is added to the base z."""

    def __init__(self, cfg: FootAnchorConfig | None = None):
        self.cfg = cfg or FootAnchorConfig()
        self._half = np.asarray(self.cfg.half_extent_m, dtype=float)
        self.offset_m = 0.0
        self.updates = 0  # map updates with at least one standing foot

    def ground_under(self, m: ElevationMap, xy: np.ndarray) -> float | None:
        """The map's height under a sole centred at xy: the median of the confident cells
        there, or None. (An upper quantile, for a sole overhanging an edge, biases every
        flat-ground reading up by a fraction of the cells' noise: measured 1 cm too low heights.)"""
        c = self.cfg
        o, res, n = m.origin, m.res, m.n
        # in Python floats: the same float64 arithmetic as on the numpy 2-vectors, without the calls
        rx, ry = (float(xy[0]) - float(o[0])) / res, (float(xy[1]) - float(o[1])) / res
        hx, hy = float(self._half[0]) / res, float(self._half[1]) / res
        i0, j0 = max(0, min(n, math.floor(rx - hx))), max(0, min(n, math.floor(ry - hy)))
        i1, j1 = max(0, min(n, math.floor(rx + hx) + 1)), max(0, min(n, math.floor(ry + hy) + 1))
        count, h = confident_median(m.elevation, m.variance, i0, i1, j0, j1, c.cell_variance)
        if count < c.min_cells or count == 0:
            return None
        return h

    def update(self, m: ElevationMap, p_mb: np.ndarray, r_mb: np.ndarray, soles_b: np.ndarray) -> None:
        c = self.cfg
        if not c.enabled or len(soles_b) == 0:
            return
        soles_m = p_mb + soles_b @ r_mb.T
        res = []
        for s in soles_m:
            g = self.ground_under(m, s[:2])
            if g is not None and abs(g - s[2] - self.offset_m) <= c.gate_m:
                res.append(g - s[2])
        if not res:
            return
        self.updates += 1
        r = float(np.mean(res))
        self.offset_m = float(np.clip(self.offset_m + c.gain * (r - self.offset_m), -c.max_offset_m, c.max_offset_m))

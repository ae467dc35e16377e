"""Per-tick compute of the GR-1 driver. Ankle part: both parallel ankles mapped per 50 Hz tick
(forward of the measured motor angles and inverse of the commanded pose, each returning its
velocity/torque Jacobian), along a moving walking-like trajectory, next to a baseline timed in
the same run: a plain numpy closed-form inverse of both ankles (no Pinocchio, no forward solve,
no Jacobian), the least any mapping has to do per tick.

    python bench/gr1_driver.py [--variant T1|T2|T3] [--ticks N] [--json]

With --json the last stdout line is one JSON object; `ankle_p99_ms` is the figure to hold
(target <= 0.2 ms). `driver_tick_p99_ms` joins it once the FSA-over-UDP driver exists.
"""
from __future__ import annotations

import argparse
import gc
import json
import time

import numpy as np

from pimd.drivers.gr1.ankle import AnkleGeometry, AnklePair

DT = 0.02  # 50 Hz


def trajectory(ticks: int) -> np.ndarray:
    """(ticks, 2, 2) poses: pitch swings through most of its range, roll about +-0.3 rad,
    the legs half a cycle apart."""
    t = np.arange(ticks) * DT
    pose = np.empty((ticks, 2, 2))
    for side, phase in enumerate((0.0, np.pi)):
        pose[:, side, 0] = -0.3 + 0.55 * np.sin(2 * np.pi * 0.9 * t + phase)
        pose[:, side, 1] = 0.3 * np.sin(2 * np.pi * 0.6 * t + phase)
    return pose


def closed_form_inverse(geometry: AnkleGeometry):
    """Baseline: both ankles' crank angles from (pitch, roll) by plain numpy, one call per tick."""
    mirror = np.array([1.0, -1.0])  # left, right
    pivots = np.array([[geometry.crank_pivot_upper, geometry.crank_pivot_lower]] * 2)
    ends = np.array([[geometry.rod_end_upper, geometry.rod_end_lower]] * 2)
    pivots[:, :, 1] *= mirror[:, None]
    ends[:, :, 1] *= mirror[:, None]
    tip = geometry.crank_tip_at_zero()
    lengths = np.array([geometry.rod_length_upper, geometry.rod_length_lower])
    const = tip @ tip - lengths**2

    def solve(pose: np.ndarray) -> np.ndarray:
        cp, sp = np.cos(pose[:, 0])[:, None], np.sin(pose[:, 0])[:, None]
        cr, sr = np.cos(pose[:, 1])[:, None], np.sin(pose[:, 1])[:, None]
        x, y, z = ends[..., 0], ends[..., 1], ends[..., 2]
        y1, z1 = cr * y - sr * z, sr * y + cr * z  # Rx(roll)
        d = np.stack((cp * x + sp * z1, y1, -sp * x + cp * z1), axis=-1) - pivots  # Ry(pitch)
        a = d[..., 0] * tip[0] + d[..., 2] * tip[2]
        b = d[..., 0] * tip[2] - d[..., 2] * tip[0]
        c = 0.5 * (np.einsum("...i,...i->...", d, d) + const)
        return np.arctan2(b, a) + np.arccos(np.clip(c / np.hypot(a, b), -1.0, 1.0))

    return solve


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def measure_ankle(variant: str, ticks: int) -> dict:
    geometry = AnkleGeometry.for_variant(variant)
    pair = AnklePair(geometry)
    poses = trajectory(ticks + 1)
    # The measured motors trail the command by one tick, as a tracking actuator would.
    measured = np.array([pair.inverse(p).motors for p in poses])
    baseline = closed_form_inverse(geometry)
    for i in range(50):  # warm-up (and the warm start)
        pair.forward(measured[i])
        pair.inverse(poses[i])
        baseline(poses[i])

    tick_s, base_s, worst_error, clamped = [], [], 0.0, 0
    gc.collect()
    for i in range(1, ticks + 1):
        t0 = time.perf_counter()
        state = pair.forward(measured[i - 1])
        command = pair.inverse(poses[i])
        t1 = time.perf_counter()
        baseline(poses[i])
        t2 = time.perf_counter()
        tick_s.append(t1 - t0)
        base_s.append(t2 - t1)
        worst_error = max(worst_error, float(np.abs(state.pose - poses[i - 1]).max()))
        clamped += int(state.clamped.any() or command.clamped.any())
    ms = 1e3
    return {
        "variant": variant,
        "ticks": ticks,
        "ankle_p50_ms": pct(tick_s, 50) * ms,
        "ankle_p99_ms": pct(tick_s, 99) * ms,
        "ankle_max_ms": max(tick_s) * ms,
        "baseline_closed_form_p50_ms": pct(base_s, 50) * ms,
        "baseline_closed_form_p99_ms": pct(base_s, 99) * ms,
        "forward_max_error_rad": worst_error,
        "clamped_ticks": clamped,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="T2", choices=["T1", "T2", "T3"])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.ticks < 1:
        ap.error("--ticks must be at least 1")

    results = measure_ankle(args.variant, args.ticks)
    # The driver part (FSA-over-UDP read/write of all 32 actuators plus the ankle mapping)
    # comes with the UDP driver and will add driver_tick_p50_ms / driver_tick_p99_ms here.
    print(f"GR-1 {results['variant']} ankles, {results['ticks']} ticks along a moving trajectory")
    print(f"  forward + inverse (+ J), both ankles: p50 {results['ankle_p50_ms']:.3f} ms  "
          f"p99 {results['ankle_p99_ms']:.3f} ms  max {results['ankle_max_ms']:.3f} ms  (target p99 <= 0.2 ms)")
    print(f"  baseline, numpy closed-form inverse:  p50 {results['baseline_closed_form_p50_ms']:.3f} ms  "
          f"p99 {results['baseline_closed_form_p99_ms']:.3f} ms")
    print(f"  forward error vs trajectory: {results['forward_max_error_rad']:.1e} rad, "
          f"clamped ticks: {results['clamped_ticks']}")
    if args.json:
        print(json.dumps(results))


if __name__ == "__main__":
    main()

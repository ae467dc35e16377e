"""How far apart the LiDAR odometry's base velocity and the stance foot's (kinematics.StanceVelocity)
are on the emulated H1 when nothing is wrong: lockstep emulation with the whole perception pipeline
(simulated Mid-360, KISS-ICP, map) and a perceptive policy that stands, hoist, stand-up, lowering,
then walk requested (the policy stands), with `--push` shoves forward and sideways. Each velocity also against the emulator's true
one. What safety's `odometry_velocity` monitor is set from.

    python bench/odometry_velocity.py [--seconds 30] [--push N] [--json]
"""
from __future__ import annotations

import asyncio
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from pimd.argparse_oneline import OneLineParser
from pimd.emulated_run import Operator, build_emulated_loop
from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain

PUSHES = ((14.0, (1.0, 0.0)), (18.0, (0.0, 1.0)), (22.0, (-1.0, 0.0)))  # robot time s, direction


def heading(v: np.ndarray, quat: np.ndarray) -> tuple[float, float]:
    w, x, y, z = quat.tolist()
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    c, s = math.cos(yaw), math.sin(yaw)
    return c * v[0] + s * v[1], c * v[1] - s * v[0]


def measure(seconds: float, push_n: float) -> dict:
    robot = load_robot_config("h1")
    with tempfile.TemporaryDirectory() as d:
        policy = load_policy(quiet_pim_artifacts(robot, Path(d) / "h1_pim")[0])
    loop, emu = build_emulated_loop(robot, make_terrain("flat"), policy)
    operator = Operator(emu, walk=True)
    rows = []  # (t, odometry - legs, odometry - truth, legs - truth), m/s
    pushes = list(PUSHES)

    def on_tick(lp) -> None:
        operator(lp)
        t = lp.clock.now()
        if pushes and t >= pushes[0][0]:
            _, (dx, dy) = pushes.pop(0)
            emu.push((push_n * dx, push_n * dy, 0.0), ticks=10)
        h = lp.heights.last
        if not lp.heights_ready or h is None or h.velocity_xy is None or lp.modes.mode.value not in ("hold", "walk"):
            return
        odo, legs = h.velocity_xy, lp.stance_velocity.xy
        truth = heading(emu.base_lin_vel_world, emu.base_quat)
        err = math.hypot(odo[0] - legs[0], odo[1] - legs[1])
        rows.append((t, err, math.hypot(odo[0] - truth[0], odo[1] - truth[1]),
                     math.hypot(legs[0] - truth[0], legs[1] - truth[1]), math.hypot(*truth)))

    asyncio.run(loop.run(int(round(seconds / loop.clock.period)), on_tick))
    loop.heights.close()
    a = np.array(rows)

    def pct(col: int) -> dict:
        return {q: round(float(np.percentile(a[:, col], int(q[1:]))), 4) for q in ("p50", "p99")} | {
            "max": round(float(a[:, col].max()), 4)}

    quiet = a[a[:, 0] < PUSHES[0][0]]  # standing, before the first shove
    runs = {}  # threshold -> the longest run of ticks above it
    for thr in (0.2, 0.3, 0.4, 0.5):
        run = best = 0
        for e in a[:, 1]:
            run = run + 1 if e > thr else 0
            best = max(best, run)
        runs[thr] = best
    return {"ticks_compared": len(a), "trips": [str(t) for t in loop.safety.trips],
            "standing_odometry_vs_legs_mps": {q: round(float(np.percentile(quiet[:, 1], int(q[1:]))), 4)
                                              for q in ("p50", "p99")} | {"max": round(float(quiet[:, 1].max()), 4)},
            "longest_run_above_mps_ticks": runs,
            "odometry_vs_legs_mps": pct(1), "odometry_vs_truth_mps": pct(2), "legs_vs_truth_mps": pct(3),
            "true_speed_max_mps": round(float(a[:, 4].max()), 3),
            "threshold": [robot.safety.odometry_velocity_error_mps, robot.safety.odometry_velocity_ticks]}


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--push", type=float, default=0.0, help="shove force, N (10 ticks; 50 topples the walking robot)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    r = measure(args.seconds, args.push)
    for k, v in r.items():
        print(f"{k:>36}: {v}")
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()

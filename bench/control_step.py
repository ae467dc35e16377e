"""Per-tick compute of the control loop vs the bare ONNX Runtime inference of the same network.

A PIM-size network (random weights, near-zero output so the robot keeps standing) is
exported, the emulated robot is stood up and put in walk, and each tick's compute is
timed (driver read, safety, observation, heights, inference, targets, write; physics
excluded). overhead = tick compute - inference in that tick. With --realtime the loop is
paced by the real-time clock for --seconds and the tick period jitter is measured.

    python bench/control_step.py [--robot h1|gr1] [--ticks N] [--realtime --seconds 60] [--json]
"""
from __future__ import annotations

import asyncio
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pimd.argparse_oneline import OneLineParser
from pimd.emulated_run import Operator, build_emulated_loop
from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.modes import Mode
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain


def pim_policy(robot_name: str, out_dir: Path):
    robot = load_robot_config(robot_name)
    return robot, load_policy(quiet_pim_artifacts(robot, out_dir / f"{robot_name}_bench")[0])


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else float("nan")


def measure(robot_name: str, ticks: int, realtime: bool, seconds: float, out_dir: Path) -> dict:
    robot, policy = pim_policy(robot_name, out_dir)
    loop, emu = build_emulated_loop(robot, make_terrain("flat"), policy, heights="ground-truth")
    operator = Operator(emu)
    walk_ticks = 0

    def warmup(lp):
        operator(lp)

    # stand up, lower, start walking (lockstep: fast)
    asyncio.run(loop.run(int(6.0 / loop.clock.period), warmup))
    assert loop.modes.mode == Mode.WALK, f"{robot_name}: not walking after warm-up ({loop.modes.mode})"
    loop.record_times = True
    asyncio.run(loop.run(ticks))
    loop.record_times = False
    walk_ticks = len(loop.times.compute)
    compute = np.array(loop.times.compute) * 1e6
    inference = np.array(loop.times.inference) * 1e6
    overhead = compute - inference
    # bare inference of the same session on the last observation
    obs = loop.observer.history.reshape(-1).copy()
    heights = np.zeros(policy.contract.n_heights, dtype=np.float32)
    bare = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        policy.act(obs, heights)
        bare.append((time.perf_counter() - t0) * 1e6)
    result = {
        "robot": robot_name,
        "walk_ticks": walk_ticks,
        "tick_p50_us": round(pct(compute, 50), 1),
        "tick_p99_us": round(pct(compute, 99), 1),
        "inference_in_tick_p99_us": round(pct(inference, 99), 1),
        "overhead_p50_us": round(pct(overhead, 50), 1),
        "overhead_p99_us": round(pct(overhead, 99), 1),
        "inference_p50_us": round(pct(bare, 50), 1),
        "inference_p99_us": round(pct(bare, 99), 1),
    }
    if realtime:
        result.update(measure_realtime(robot, policy, seconds))
    return result


def measure_realtime(robot, policy, seconds: float) -> dict:
    loop, emu = build_emulated_loop(robot, make_terrain("flat"), policy, realtime=True, heights="ground-truth")
    operator = Operator(emu)
    stamps: list[float] = []

    def on_tick(lp):
        stamps.append(time.monotonic())
        operator(lp)

    asyncio.run(loop.run(int(seconds / loop.clock.period), on_tick))
    periods = np.diff(stamps)
    jitter = np.abs(periods - loop.clock.period) * 1e3
    return {"realtime_s": seconds, "jitter_p50_ms": round(pct(jitter, 50), 4), "jitter_p99_ms": round(pct(jitter, 99), 4),
            "jitter_max_ms": round(float(jitter.max()), 4), "realtime_overruns": loop.clock.overruns,
            "realtime_final_mode": loop.modes.mode.value}


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", choices=("h1", "gr1"), help="one robot (default: both)")
    p.add_argument("--ticks", type=int, default=1500, help="walk ticks timed per robot")
    p.add_argument("--realtime", action="store_true", help="also run in real time and measure tick jitter")
    p.add_argument("--seconds", type=float, default=60.0, help="real-time run length")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    robots = [args.robot] if args.robot else ["h1", "gr1"]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in robots:
            res = measure(r, args.ticks, args.realtime, args.seconds, Path(tmp))
            results[r] = res
            print(f"{r}: tick p50 {res['tick_p50_us']} us p99 {res['tick_p99_us']} us | overhead (tick - inference) "
                  f"p50 {res['overhead_p50_us']} us p99 {res['overhead_p99_us']} us (target <= 100) | bare ORT "
                  f"inference p50 {res['inference_p50_us']} us p99 {res['inference_p99_us']} us")
            if args.realtime:
                print(f"{r}: realtime {args.seconds:.0f} s: period jitter p50 {res['jitter_p50_ms']} ms "
                      f"p99 {res['jitter_p99_ms']} ms (target <= 1) max {res['jitter_max_ms']} ms, "
                      f"overruns {res['realtime_overruns']}")
    if args.json:
        top = results[robots[0]]
        out = {"overhead_p99_us": top["overhead_p99_us"], "inference_p99_us": top["inference_p99_us"],
               "jitter_p99_ms": top.get("jitter_p99_ms"), "robot": robots[0], "per_robot": results}
        print(json.dumps(out))


if __name__ == "__main__":
    main()

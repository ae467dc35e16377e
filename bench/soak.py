"""Soak: the daemon on the emulated robot for M robot-time minutes (lockstep) with random
velocity commands changing every few seconds, after the operator script has stood it up,
lowered it and started walking. Measured: resident memory growth after a warm-up, tick
compute overruns against the real-time period (single ones and streaks as long as the
overrun monitor's), and safety trips. Next to it, in a fresh process of the same run: the
memory growth of the same number of bare emulator ticks (physics and state reads, no loop).

    python bench/soak.py [--minutes 30] [--robot h1|gr1] [--policy FILE] [--seed N] [--json]
"""
from __future__ import annotations

import asyncio
import gc
import json
import multiprocessing
import resource
import sys
import time

import numpy as np

from pimd.argparse_oneline import OneLineParser
from pimd.cli import default_policy
from pimd.daemon_services import DaemonServices
from pimd.drivers.base import JointCommand
from pimd.drivers.emulator import Emulator
from pimd.emulated_run import GroundTruthLog, Operator, build_emulated_loop
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.operator_commands import VelocityLimits
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.sdnotify import Notifier
from pimd.terrain import make_terrain

CHANGE_S = (2.0, 5.0)  # a new random velocity command after this many seconds (uniform)
SAMPLE_S = 60.0  # memory sampled once per robot-time minute


def rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # peak, where /proc is missing


def measured_rss() -> float:
    gc.collect()
    return rss_mb()


class TickTimer:
    """Wraps the loop's clock: the time from the end of one wait (physics) to the start of the
    next is that tick's compute; counts ticks over the period and streaks of them."""

    def __init__(self, clock, streak_ticks: int):
        self.clock = clock
        self.period = clock.period
        self.streak_ticks = streak_ticks
        self.tick_overruns = 0
        self.streaks = 0
        self.max_ms = 0.0
        self._run = 0
        self._ready = None

    @property
    def overruns(self) -> int:  # the loop's overrun monitor sees robot time (lockstep: never late)
        return self.clock.overruns

    @property
    def late_streak(self) -> int:
        return self.clock.late_streak

    def now(self) -> float:
        return self.clock.now()

    def tick_done(self) -> None:
        if self._ready is None:
            return
        dt = time.perf_counter() - self._ready
        self.max_ms = max(self.max_ms, dt * 1e3)
        if dt > self.period:
            self.tick_overruns += 1
            self._run += 1
            if self._run == self.streak_ticks:
                self.streaks += 1
        else:
            self._run = 0

    async def wait(self) -> None:
        await self.clock.wait()
        self._ready = time.perf_counter()


def soak(robot_name: str, policy_path: str | None, minutes: float, seed: int, out) -> None:
    robot = load_robot_config(robot_name)
    policy = load_policy(policy_path or default_policy(robot_name))
    loop, emu = build_emulated_loop(robot, make_terrain("flat"), policy)
    timer = TickTimer(loop.clock, robot.safety.overrun_streak_ticks)
    loop.clock = timer
    services = DaemonServices(robot.robot, notifier=Notifier({})).start()  # defaults: what `pimd --emulate` runs
    operator = Operator(emu)
    truth = GroundTruthLog(emu, robot.safety.base_height_min, robot.safety.max_tilt_rad)
    rng = np.random.default_rng(seed)
    limits = VelocityLimits()
    period = loop.clock.period
    total = int(round(minutes * 60.0 / period))
    warmup = int(round(min(60.0, 0.2 * minutes * 60.0) / period))
    state = {"next_change": 0, "changes": 0, "rss0": None, "samples": []}

    def on_tick(lp: ControlLoop) -> None:
        timer.tick_done()
        operator(lp)
        truth(lp)
        services.on_tick(lp)
        i = lp.ticks
        if lp.modes.mode == Mode.WALK and i >= state["next_change"]:
            lp.set_velocity(*(rng.uniform(*r) for r in (limits.vx, limits.vy, limits.wz)))
            state["next_change"] = i + int(rng.uniform(*CHANGE_S) / period)
            state["changes"] += 1
        if i == warmup:
            state["rss0"] = measured_rss()
        if i > warmup and (i - warmup) % int(SAMPLE_S / period) == 0:
            state["samples"].append(round(measured_rss() - state["rss0"], 2))
            print(f"  soak: {i * period / 60:.0f} min robot time, rss +{state['samples'][-1]:.1f} MB, "
                  f"mode {lp.modes.mode.value}, trips {len(lp.safety.trips)}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    try:
        asyncio.run(loop.run(total, on_tick))
    finally:
        services.close()
    rss1 = measured_rss()
    out.put({"ticks": loop.ticks, "wall_s": round(time.perf_counter() - t0, 1),
             "memory_growth_mb": round(rss1 - state["rss0"], 2), "rss_end_mb": round(rss1, 1),
             "growth_per_minute_mb": state["samples"], "tick_overruns": timer.tick_overruns,
             "overrun_streaks": timer.streaks, "max_tick_ms": round(timer.max_ms, 2),
             "trips": [str(t) for t in loop.safety.trips], "final_mode": loop.modes.mode.value,
             "fell": truth.fell, "velocity_changes": state["changes"],
             "period_ms": period * 1e3, "loop_overruns": loop.clock.overruns})


def bare_emulator(robot_name: str, minutes: float, out) -> None:
    """The same number of emulator ticks, holding the default pose: physics and state reads only."""
    robot = load_robot_config(robot_name)
    emu = Emulator(robot, make_terrain("flat"))
    n = len(robot.joint_names)
    q = np.array([robot.default_pose[j] for j in robot.joint_names])
    emu.apply(JointCommand(q=q, dq=np.zeros(n), kp=np.array([robot.stand.kp[j] for j in robot.joint_names]),
                           kd=np.array([robot.stand.kd[j] for j in robot.joint_names]), tau_ff=np.zeros(n)))
    period = emu.cfg.physics_dt * emu.cfg.decimation
    total = int(round(minutes * 60.0 / period))
    warmup = int(round(min(60.0, 0.2 * minutes * 60.0) / period))
    t0 = time.perf_counter()
    rss0 = 0.0
    for i in range(total):
        emu.step_tick()
        emu.state(time.monotonic())
        if i == warmup:
            rss0 = measured_rss()
    out.put({"ticks": total, "wall_s": round(time.perf_counter() - t0, 1),
             "memory_growth_mb": round(measured_rss() - rss0, 2)})


def in_fresh_process(fn, *args) -> dict:
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=fn, args=(*args, q))
    p.start()
    try:
        result = q.get()
    finally:
        p.join()
    if p.exitcode != 0:
        raise SystemExit(f"soak: {fn.__name__} failed (exit {p.exitcode})")
    return result


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=30.0, help="robot-time minutes (lockstep)")
    p.add_argument("--robot", choices=("h1", "gr1"), default="h1")
    p.add_argument("--policy", help="exported policy (default: the bundled stand policy)")
    p.add_argument("--seed", type=int, default=0, help="random velocity commands")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if args.minutes <= 0:
        p.error(f"--minutes must be positive, got {args.minutes}")
    res = in_fresh_process(soak, args.robot, args.policy, args.minutes, args.seed)
    base = in_fresh_process(bare_emulator, args.robot, args.minutes)
    print(f"{args.robot}: {args.minutes:g} min robot time, {res['ticks']} ticks in {res['wall_s']} s wall, "
          f"{res['velocity_changes']} velocity commands, final mode {res['final_mode']}, fell {res['fell']}")
    print(f"memory growth after warm-up: daemon {res['memory_growth_mb']} MB (target < 20) | bare emulator, same ticks: "
          f"{base['memory_growth_mb']} MB")
    print(f"per minute (daemon, MB since warm-up): {res['growth_per_minute_mb']}")
    print(f"tick compute over the {res['period_ms']:.0f} ms period (wall clock): {res['tick_overruns']} ticks, "
          f"{res['overrun_streaks']} streaks (target 0), max {res['max_tick_ms']} ms; loop clock overruns "
          f"{res['loop_overruns']}")
    print(f"trips: {len(res['trips'])} (target 0)" + "".join(f"\n  {t}" for t in res["trips"]))
    if args.json:
        print(json.dumps({"memory_growth_mb": res["memory_growth_mb"], "overrun_streaks": res["overrun_streaks"],
                          "trips": len(res["trips"]), "baseline_memory_growth_mb": base["memory_growth_mb"],
                          "tick_overruns": res["tick_overruns"], "max_tick_ms": res["max_tick_ms"],
                          "trip_causes": res["trips"], "minutes": args.minutes, "robot": args.robot,
                          "ticks": res["ticks"], "final_mode": res["final_mode"], "fell": res["fell"]}))


if __name__ == "__main__":
    main()

"""`pimd-eval`: a policy's success rate on the emulated courses, over randomised trials of the
daemon's own loop (pimd/eval_trial.py), in parallel processes."""
from __future__ import annotations

import json
import logging
import os
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from multiprocessing import get_context

import numpy as np

from pimd.argparse_oneline import OneLineParser
from pimd.cli import add_policy_flags, add_robot_flags, check_velocity, default_policy, heights_source
from pimd.errors import PimdError
from pimd.eval_stats import tally
from pimd.eval_trial import OUTCOMES, PUSH_EVERY_S, PUSH_FIRST_S, PUSH_S, START_XY_M, Conditions, TrialResult, run_trial
from pimd.terrain import TERRAIN_NAMES, Terrain

MAX_TRIALS = 10_000
WALK_S_PER_M = 2.5  # default walk time per metre to the goal (0.4 m/s on average), at least MIN_WALK_S
MIN_WALK_S = 20.0
MAX_WALK_S = 3600.0
JOBS_PER_CPU = 4


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def parser() -> OneLineParser:
    p = OneLineParser(prog="pimd-eval", description="Success rate of a policy on emulated courses: trials of the "
                                                    "daemon's loop from randomised starts.")
    add_robot_flags(p)
    add_policy_flags(p)
    p.add_argument("--world-model", metavar="FILE",
                   help="this MJCF is the emulated robot (joints, actuators, base matched by name); the daemon keeps "
                        "the robot config's model for its kinematics")
    p.add_argument("--terrain", action="append", metavar="NAME",
                   help=f"course ({', '.join(TERRAIN_NAMES)}); repeat for several; default flat")
    p.add_argument("--trials", type=int, default=20, help="trials per terrain (default 20)")
    p.add_argument("--push", type=float, default=0.0, metavar="N",
                   help=f"pushes of N newtons on the base (at its centre of mass), horizontal, in a random direction, "
                        f"each held {PUSH_S:g} s (an impulse of {PUSH_S:g}*N N*s): the first {PUSH_FIRST_S[0]:g}-"
                        f"{PUSH_FIRST_S[1]:g} s into the walk, then every {PUSH_EVERY_S[0]:g}-{PUSH_EVERY_S[1]:g} s "
                        "(uniform); default 0, none")
    p.add_argument("--time", type=float, metavar="S",
                   help=f"walk seconds each trial has to cross the goal (robot time, after the start-up); default "
                        f"{WALK_S_PER_M:g} s per metre to the goal, at least {MIN_WALK_S:g}")
    p.add_argument("--goal-m", type=float, metavar="M",
                   help="the goal line M metres ahead of the spawn point instead of the course's own")
    p.add_argument("--seed", type=int, default=0, help="seed of the trials' randomisation (default 0)")
    p.add_argument("--jobs", type=int, help="trials run in parallel processes (default: min(CPUs, trials))")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object on the last line")
    p.add_argument("-v", "--verbose", action="store_true", help="the daemon's own log lines (trips, warnings) "
                                                                 "from every trial")
    return p


@dataclass(frozen=True)
class Trial:
    terrain: Terrain
    index: int
    conditions: Conditions
    walk_s: float


@dataclass(frozen=True)
class Setup:
    """What every trial shares; a worker process loads the robot and the policy from it once."""

    robot: str
    variant: str | None
    policy: str
    backend: str | None
    velocity: tuple[float, float, float]
    heights: str
    verbose: bool
    world_model: str | None = None


def _configure_logging(verbose: bool) -> None:
    """The daemon's log lines only with -v: a trip is a trial's verdict, in the progress and the table."""
    logging.basicConfig(level=logging.WARNING if verbose else logging.CRITICAL,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _in_range(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    if not (low < value if low_open else low <= value) or not value <= high:  # NaN fails too
        raise PimdError(f"--{name} {value:g}: needs a number {'above' if low_open else 'from'} {low:g} "
                        f"{'up to' if low_open else 'to'} {high:g}")


def check_args(args) -> tuple[list[Terrain], int, float | None]:
    """The courses, the jobs and the walk time, or a PimdError naming the flag."""
    from pimd.terrain import make_terrain

    if not 1 <= args.trials <= MAX_TRIALS:
        raise PimdError(f"--trials {args.trials}: needs an integer from 1 to {MAX_TRIALS}")
    if not 0 <= args.seed < 2**63:
        raise PimdError(f"--seed {args.seed}: needs an integer from 0 to 2**63 - 1")
    _in_range("push", args.push, 0.0, 1e5)
    if args.time is not None:
        _in_range("time", args.time, 0.0, MAX_WALK_S, low_open=True)
    names = args.terrain or ["flat"]
    twice = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if twice is not None:
        raise PimdError(f"--terrain {twice}: given twice")
    terrains = [make_terrain(n) for n in names]
    if args.goal_m is not None:
        _in_range("goal-m", args.goal_m, 2 * START_XY_M, 100.0, low_open=True)  # ahead of every randomised start
        terrains = [replace(t, goal_x=args.goal_m) for t in terrains]
    cpus = cpu_count()
    if args.jobs is not None and not 1 <= args.jobs <= JOBS_PER_CPU * cpus:
        raise PimdError(f"--jobs {args.jobs}: needs an integer from 1 to {JOBS_PER_CPU * cpus} "
                        f"({JOBS_PER_CPU} per CPU; this machine has {cpus})")
    total = args.trials * len(terrains)
    jobs = min(args.jobs if args.jobs is not None else cpus, total)
    return terrains, jobs, args.time


def trials_for(terrains: list[Terrain], n: int, seed: int, walk_s: float | None, push_n: float) -> list[Trial]:
    """Trial i on a course draws its conditions from (seed, course name, i): the same trial whatever else runs."""
    out = []
    for t in terrains:
        w = walk_s if walk_s is not None else max(MIN_WALK_S, WALK_S_PER_M * t.goal_x)
        for i in range(n):
            rng = np.random.default_rng([seed, zlib.crc32(t.name.encode()), i])
            out.append(Trial(t, i, Conditions.draw(rng, w, push_n), w))
    return out


_worker: dict = {}


def _start_worker(setup: Setup) -> None:
    from pimd.robot_config import load_robot_config
    from pimd.runtime import load_policy

    _configure_logging(setup.verbose)
    _worker["robot"] = load_robot_config(setup.robot, setup.variant)
    _worker["policy"] = load_policy(setup.policy, setup.backend)
    _worker["setup"] = setup


def _run(trial: Trial) -> TrialResult:
    s = _worker["setup"]
    return run_trial(_worker["robot"], trial.terrain, _worker["policy"], trial.conditions, velocity=s.velocity,
                     walk_s=trial.walk_s, heights=s.heights, world_model=s.world_model)


class Progress:
    """On a terminal a bar, redrawn in place; otherwise one line per finished trial."""

    def __init__(self, total: int, stream=None):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.total, self.done = total, 0
        self.counts = dict.fromkeys(OUTCOMES, 0)

    def __call__(self, trial: Trial, r: TrialResult, n_per_terrain: int) -> None:
        self.done += 1
        self.counts[r.outcome] += 1
        if self.tty:
            width = 30
            filled = round(width * self.done / self.total)
            counts = "  ".join(f"{k} {v}" for k, v in self.counts.items())
            print(f"\rpimd-eval [{'#' * filled}{'-' * (width - filled)}] {self.done}/{self.total}  {counts}",
                  end="", file=self.stream, flush=True)
            return
        why = f", first trip {r.first_trip}" if r.first_trip else ""
        print(f"pimd-eval: {trial.terrain.name} trial {trial.index + 1}/{n_per_terrain}: {r.outcome} (walked "
              f"{r.walked_s:.1f} s, {r.distance_x:+.2f} m{why}) [{self.done}/{self.total}]", file=self.stream,
              flush=True)

    def close(self) -> None:
        if self.tty and self.done:
            print(file=self.stream)


def run_all(setup: Setup, trials: list[Trial], jobs: int, on_done, robot, policy) -> list[TrialResult]:
    """Results in the order of `trials`. With one job they run in this process, on `robot` and `policy`;
    with more, in worker processes that load their own from `setup`."""
    results: list[TrialResult | None] = [None] * len(trials)
    if jobs == 1:
        _worker.update(robot=robot, policy=policy, setup=setup)
        for i, t in enumerate(trials):
            results[i] = _run(t)
            on_done(t, results[i])
        return results
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn"), initializer=_start_worker,
                             initargs=(setup,)) as pool:
        try:
            futures = {pool.submit(_run, t): i for i, t in enumerate(trials)}
            for f in as_completed(futures):
                i = futures[f]
                results[i] = f.result()
                on_done(trials[i], results[i])
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return results


def report(setup: Setup, robot, policy, terrains: list[Terrain], trials: list[Trial], results: list[TrialResult],
           seed: int, push_n: float) -> list[dict]:
    """One dict per terrain: the JSON keys, robot and policy included."""
    out = []
    for terrain in terrains:
        mine = [(t, r) for t, r in zip(trials, results) if t.terrain is terrain]
        out.append({
            "robot": robot.robot, "variant": robot.variant, "policy": str(policy.path), "terrain": terrain.name,
            **tally([r for _, r in mine], setup.velocity[0]),
            "goal_x": round(terrain.goal_x, 3), "walk_s": mine[0][0].walk_s,
            "vx": setup.velocity[0], "vy": setup.velocity[1], "wz": setup.velocity[2], "push_n": push_n,
            "heights": setup.heights if policy.contract.heights is not None else None, "seed": seed,
        })
    return out


def print_table(rows: list[dict]) -> None:
    r0 = rows[0]
    heights = r0["heights"] or "none (blind policy)"
    print(f"robot {r0['robot']}{' ' + r0['variant'] if r0['variant'] else ''}, policy {r0['policy']}")
    print(f"command vx {r0['vx']:g} m/s, vy {r0['vy']:g} m/s, wz {r0['wz']:g} rad/s; push {r0['push_n']:g} N; "
          f"heights {heights}; seed {r0['seed']}")
    head = (f"{'terrain':<12} {'goal':>7} {'walk':>6} {'success':>9} {'rate':>7} {'95% CI':>15} {'falls':>6} "
            f"{'tripped':>8} {'timeouts':>9} {'vel.err':>9}  trips (first, by kind)")
    print(head)
    for r in rows:
        ci = f"[{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]"
        err = "-" if r["velocity_error"] is None else f"{r['velocity_error']:.3f}"
        trips = ", ".join(f"{k} {v}" for k, v in r["trips"].items()) or "-"
        print(f"{r['terrain']:<12} {r['goal_x']:>5.2f} m {r['walk_s']:>4.0f} s {r['successes']:>4}/{r['trials']:<4} "
              f"{100 * r['success_rate']:>6.1f}% {ci:>15} {r['falls']:>6} {r['tripped']:>8} {r['timeouts']:>9} "
              f"{err:>9}  {trips}")


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    _configure_logging(args.verbose)
    try:
        return run(args)
    except PimdError as e:
        print(f"pimd-eval: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pimd-eval: interrupted", file=sys.stderr)
        return 130


def run(args) -> int:
    from pimd.operator_commands import VelocityLimits
    from pimd.robot_config import load_robot_config
    from pimd.runtime import load_policy

    robot = load_robot_config(args.robot, args.variant)
    velocity = check_velocity(args, VelocityLimits())  # the limits the loop clamps to without a services config
    heights = heights_source(args.heights, robot)
    terrains, jobs, walk_s = check_args(args)
    policy_path = str(args.policy or default_policy(robot.robot))
    policy = load_policy(policy_path, args.backend)
    policy.contract.check_against(robot, policy_path)
    if args.world_model is not None:  # refused here in one line, not in every worker
        from pimd.drivers.emulator import Emulator

        Emulator(robot, terrains[0], model_path=args.world_model)
    setup = Setup(args.robot, args.variant, policy_path, args.backend, velocity, heights, args.verbose,
                  args.world_model)
    trials = trials_for(terrains, args.trials, args.seed, walk_s, args.push)
    progress = Progress(len(trials))
    t0 = time.perf_counter()
    try:
        results = run_all(setup, trials, jobs, lambda t, r: progress(t, r, args.trials), robot, policy)
    finally:
        progress.close()
    wall = time.perf_counter() - t0
    rows = report(setup, robot, policy, terrains, trials, results, args.seed, args.push)
    print_table(rows)
    print(f"{len(trials)} trials in {wall:.1f} s wall time, {jobs} job{'s' if jobs > 1 else ''}")
    if args.json:
        extra = {"jobs": jobs, "wall_s": round(wall, 2)}
        one = rows[0] | extra if len(rows) == 1 else {"robot": robot.robot, "policy": policy_path, "terrains": rows,
                                                      **extra}
        print(json.dumps(one))
    return 0


if __name__ == "__main__":
    sys.exit(main())

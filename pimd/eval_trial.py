"""One pimd-eval trial: the daemon's emulated run (the loop, modes, safety, observation and runtime
of `pimd --emulate`, with its operator script: stand up on the hoist, lower, walk) on a course,
from a randomised start, judged from the emulator's ground truth: did the base cross the course's
goal line within the walk time, without a fall and without a safety trip."""
from __future__ import annotations

import asyncio
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from pimd.drivers.emulator import Emulator
from pimd.emulated_run import GroundTruthLog, Operator, build_emulated_loop, paced_like_training
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.observation import yaw_of
from pimd.robot_config import RobotConfig
from pimd.runtime import Policy
from pimd.terrain import Terrain
from pimd.train.config import RandomizationConfig

START_XY_M = 0.05  # start offset: uniform within +-5 cm, along and across the course
START_YAW_RAD = math.radians(5.0)  # and +-5 degrees of heading
FRICTION = RandomizationConfig().friction  # sliding friction, uniform: the range pimd-train randomises over
PUSH_S = 0.2  # each push holds its force this long: N newtons give an impulse of 0.2 * N N*s
PUSH_FIRST_S = (1.0, 3.0)  # the first push, uniform in this window of walk time
PUSH_EVERY_S = (3.0, 5.0)  # then one every this many seconds (uniform)
STARTUP_LIMIT_S = 15.0  # hoist, stand-up, lowering and the walk request (about 5 s): a trial not walking by then ends
TRIP_WATCH_S = 2.0  # after a safety trip the run goes on this long (damped, the robot may still fall)

OUTCOMES = ("success", "fall", "trip", "timeout")


@dataclass(frozen=True)
class Conditions:
    """What varies between trials: drawn once per trial from its own seed."""

    start_x: float
    start_y: float
    start_yaw: float
    friction: float
    noise_seed: int  # the emulator's sensor noise
    pushes: tuple[tuple[float, float], ...]  # (seconds into the walk, direction in rad about +z from +x)
    push_n: float

    @classmethod
    def draw(cls, rng: np.random.Generator, walk_s: float, push_n: float) -> "Conditions":
        x, y = rng.uniform(-START_XY_M, START_XY_M, 2)
        yaw = rng.uniform(-START_YAW_RAD, START_YAW_RAD)
        friction = rng.uniform(*FRICTION)
        noise_seed = int(rng.integers(2**31))
        pushes = []
        t = rng.uniform(*PUSH_FIRST_S)
        while push_n > 0 and t < walk_s:
            pushes.append((float(t), float(rng.uniform(0.0, 2.0 * math.pi))))
            t += rng.uniform(*PUSH_EVERY_S)
        return cls(float(x), float(y), float(yaw), float(friction), noise_seed, tuple(pushes), float(push_n))


@dataclass(frozen=True)
class TrialResult:
    outcome: str  # one of OUTCOMES: success, else fall (ground truth or the daemon's fall monitor), trip, timeout
    first_trip: str | None  # the first safety trip's monitor (e.g. 'torque_saturation:left_knee_joint')
    walked_s: float  # walk time until the trial ended (or until its first fall or trip)
    distance_x: float  # base travel along +x from the spawn point, m
    mean_vx: float | None  # the base's mean forward velocity over that walk time, m/s (None: it never walked)
    conditions: Conditions


class _Ended(BaseException):
    """The trial's verdict is in: the run ends the way the daemon's does (the driver damps). A
    BaseException, so that the loop's guard against failing after-tick work lets it through."""


class _Judge:
    """After each tick: pushes on schedule, the walk-phase velocity, and the verdict."""

    def __init__(self, emu: Emulator, truth: GroundTruthLog, goal_x: float, walk_s: float, conditions: Conditions):
        self.emu, self.truth, self.goal_x, self.walk_s, self.cond = emu, truth, goal_x, walk_s, conditions
        self.pushes = list(conditions.pushes)
        self.walk_from: float | None = None
        self.walked_s = 0.0
        self.v_sum, self.v_n = 0.0, 0
        self.trip_at: float | None = None
        self.outcome: str | None = None

    def __call__(self, loop: ControlLoop) -> None:
        t = loop.clock.now() - loop.started_at
        failed = self.truth.fell or bool(loop.safety.trips)
        if self.trip_at is None and loop.safety.trips:
            self.trip_at = t
        if self.truth.fell:
            self._end("fall")
        if self.trip_at is not None and t - self.trip_at >= TRIP_WATCH_S:
            self._end("trip")
        if self.walk_from is None:
            if loop.modes.mode == Mode.WALK:
                self.walk_from = t
            elif t >= STARTUP_LIMIT_S and self.trip_at is None:
                self._end("timeout")
            return
        walk_t = t - self.walk_from
        if not failed:
            self.walked_s = walk_t
            v = self.emu.base_lin_vel_world
            yaw = yaw_of(self.emu.base_quat)
            self.v_sum += math.cos(yaw) * v[0] + math.sin(yaw) * v[1]  # along the base's heading
            self.v_n += 1
            if float(self.emu.base_pos[0]) >= self.goal_x:
                self._end("success")
        if self.pushes and walk_t >= self.pushes[0][0]:
            _, direction = self.pushes.pop(0)
            n = self.cond.push_n
            self.emu.push((n * math.cos(direction), n * math.sin(direction), 0.0),
                          ticks=max(1, round(PUSH_S / loop.clock.period)))
        if walk_t >= self.walk_s and self.trip_at is None:
            self._end("timeout")

    def _end(self, outcome: str) -> None:
        self.outcome = outcome
        raise _Ended


def run_trial(robot: RobotConfig, terrain: Terrain, policy: Policy, conditions: Conditions, *,
              velocity: tuple[float, float, float], walk_s: float, heights: str,
              world_model: str | None = None) -> TrialResult:
    """`terrain.goal_x` is the goal line; `walk_s` the walk time the base has to cross it."""
    cfg = dataclasses.replace(paced_like_training(policy, None), seed=conditions.noise_seed,
                              spawn_xy=(conditions.start_x, conditions.start_y), spawn_yaw=conditions.start_yaw,
                              friction=conditions.friction)
    loop, emu = build_emulated_loop(robot, terrain, policy, emulator_cfg=cfg, heights=heights, world_model=world_model)
    loop.set_velocity(*velocity)
    operator = Operator(emu)
    truth = GroundTruthLog(emu, robot.safety.base_height_min, robot.safety.max_tilt_rad)
    judge = _Judge(emu, truth, terrain.goal_x, walk_s, conditions)

    def on_tick(lp: ControlLoop) -> None:
        operator(lp)
        truth(lp)
        judge(lp)

    ticks = math.ceil((STARTUP_LIMIT_S + walk_s + TRIP_WATCH_S) / policy.contract.dt) + 1  # the judge ends it first
    try:
        asyncio.run(loop.run(ticks, on_tick))
    except _Ended:
        pass
    finally:
        if hasattr(loop.heights, "close"):
            loop.heights.close()
    trips = loop.safety.trips
    outcome = judge.outcome or "timeout"
    if outcome != "success" and (truth.fell or any(t.monitor == "fall_tilt" for t in trips)):
        outcome = "fall"  # seen by ground truth or by the daemon's own fall monitor, as pimd's summary counts one
    return TrialResult(outcome=outcome, first_trip=trips[0].monitor if trips else None,
                       walked_s=round(judge.walked_s, 3),
                       distance_x=round(float(emu.base_pos[0]) - truth.start_x, 4),
                       mean_vx=round(float(judge.v_sum / judge.v_n), 4) if judge.v_n else None, conditions=conditions)

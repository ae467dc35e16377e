"""One fault run: a fresh control loop (real safety, modes, observer, policy) around a copy of an
emulated robot that already stands on its own, with the fault injectors in place, and a
per-tick record of what the loop did.

Tick numbering: tick i is the loop's i-th call of `tick()`. A hook scheduled `at(i)` runs
between ticks i-1 and i (like operator input), so tick i is the first to see what it does."""
from __future__ import annotations

import asyncio
import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fault_injectors import FaultyClock, FaultyDriver, FaultyHeights, FaultyPolicy
from pimd.clock import LockstepClock
from pimd.drivers.emulated import EmulatedDriver
from pimd.drivers.emulator import Emulator
from pimd.emulated_run import PASSIVE_S, build_emulated_loop
from pimd.heights import GroundTruthHeights
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.robot_config import RobotConfig
from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.runtime import Policy, load_policy
from pimd.safety import Reaction
from pimd.terrain import Terrain

SETTLE_S = 1.0  # standing on its own this long after the hoist let go before the snapshot
WARMUP_LIMIT_S = 12.0


def stand_alone(robot: RobotConfig, terrain: Terrain, policy: Policy) -> Emulator:
    """Stand the emulated robot up on the hoist, lower it, let the hoist go and settle; returns
    the emulator in that state (copy it for each run: physics, hoist and noise generator)."""
    loop, emu = build_emulated_loop(robot, terrain, policy)
    released: list[float] = []

    def operator(lp: ControlLoop) -> None:
        t = lp.clock.now()  # lockstep: robot time from 0
        if lp.modes.mode == Mode.PASSIVE and t >= PASSIVE_S and not lp.modes.history:
            lp.request("stand")
        if not released and not emu.hoist.attached:
            released.append(t)

    chunk = int(0.5 / loop.clock.period)
    while loop.clock.now() < WARMUP_LIMIT_S and not (released and loop.clock.now() >= released[0] + SETTLE_S):
        asyncio.run(loop.run(chunk, operator))
    assert loop.modes.mode == Mode.HOLD and not emu.hoist.attached, (loop.modes.mode, emu.hoist.attached)
    assert loop.safety.latched is None, loop.safety.latched
    return copy.deepcopy(emu)


def pim_policy(robot: RobotConfig, out_dir: Path) -> Policy:
    """A perceptive network with near-zero output: the robot stands while the walk path runs."""
    return load_policy(quiet_pim_artifacts(robot, out_dir / f"{robot.robot}_fault_pim")[0])


@dataclass
class TickRecord:
    tick: int
    t: float  # the loop clock during the tick
    mode: Mode  # after the tick
    kp: np.ndarray  # of the command the robot got in the tick
    kd: np.ndarray
    velocity_seen: np.ndarray | None  # the command in the observation pushed this tick (unscaled)
    tau: np.ndarray | None  # torque the written command asks for at the tick's measured state
    tilt: float  # true base tilt at the tick's state, rad
    late_streak: int
    overruns: int
    latched: str | None


class Harness:
    """`phase` HOLD or WALK: the mode the run starts in (walk with `velocity` commanded)."""

    def __init__(self, robot: RobotConfig, standing: Emulator, policy: Policy, phase: Mode, *, seed: int,
                 velocity: tuple[float, float, float] = (0.4, 0.0, 0.3)):
        self.robot = robot
        self.emu = copy.deepcopy(standing)
        self.emu.rng = np.random.default_rng(seed)
        self.driver = FaultyDriver(EmulatedDriver(self.emu))
        self.policy = FaultyPolicy(policy)
        contract = policy.contract
        self.clock = FaultyClock(LockstepClock(contract.dt, self.emu.step_tick))
        self.heights = None
        if contract.heights is not None:
            emu = self.emu
            self.heights = FaultyHeights(GroundTruthHeights(self.emu.terrain, contract.heights,
                                                            lambda: (emu.base_pos, emu.base_quat)))
        self.loop = ControlLoop(robot, self.driver, self.policy, self.clock, self.heights)
        self.loop.modes.enter(Mode.HOLD, 0.0, "standing snapshot")
        self.loop.heights_ready = True  # a robot that stood this long has its heights flowing
        self.velocity = np.array(velocity)
        self.loop.set_velocity(*velocity)
        if phase == Mode.WALK:
            assert self.loop.request("walk")
        start = 0
        for term in contract.obs_terms:
            if term.name == "commands":
                self._cmd = slice(start, start + term.dim)
                self._cmd_scale = term.scale_vector()
            start += term.dim
        self._newest = 0 if contract.history_order == "newest_first" else -1
        self.records: list[TickRecord] = []  # records[i] is tick i
        self.ticks_run = 0  # ticks asked of loop.run, all calls together
        self.notes: dict = {}  # what injections and hooks want to remember
        self._hooks: dict[int, list[Callable[[Harness], None]]] = {}
        self.every_tick: list[Callable[[Harness], None]] = []  # run between all ticks, after the `at` hooks

    def at(self, tick: int, fn: Callable[["Harness"], None]) -> None:
        self._hooks.setdefault(tick, []).append(fn)

    @property
    def next_tick(self) -> int:
        """Between ticks: the index of the tick that comes next. (Not loop.ticks: a tick
        that raised does not advance that counter.)"""
        return len(self.records)

    def run(self, ticks: int) -> None:
        self.ticks_run += ticks
        asyncio.run(self.loop.run(ticks, self._on_tick))

    def _on_tick(self, lp: ControlLoop) -> None:
        self.records.append(self._record(lp))
        for fn in self._hooks.pop(self.next_tick, []):
            fn(self)
        for fn in self.every_tick:
            fn(self)

    def _record(self, lp: ControlLoop) -> TickRecord:
        cmd, s, mode = self.driver.written, lp.state, lp.modes.mode
        seen = tau = None
        if mode in (Mode.HOLD, Mode.WALK):  # the observer was pushed in this tick
            seen = lp.observer.history[self._newest, self._cmd] / self._cmd_scale
        if mode not in (Mode.PASSIVE, Mode.DAMP):
            tau = cmd.kp * (cmd.q - s.q) + cmd.kd * (cmd.dq - s.dq) + cmd.tau_ff
        latched = lp.safety.latched
        return TickRecord(tick=len(self.records), t=lp.clock.now(), mode=mode, kp=cmd.kp.copy(), kd=cmd.kd.copy(),
                          velocity_seen=seen, tau=tau, tilt=self.emu.tilt(), late_streak=lp.clock.late_streak,
                          overruns=lp.clock.overruns,
                          latched=None if latched is None else latched.monitor)

    # --- what happened --------------------------------------------------------------
    def reaction_tick(self, since: int, reaction: Reaction) -> int | None:
        """The first tick >= `since` whose output shows `reaction`: damp = the damping command
        written; stop = a zero velocity command in the policy's observation."""
        for r in self.records[since:]:
            if reaction == Reaction.DAMP and r.mode == Mode.DAMP and not r.kp.any():
                return r.tick
            if reaction == Reaction.STOP and r.velocity_seen is not None and not r.velocity_seen.any():
                return r.tick
        return None

    def first_tick(self, since: int, cond: Callable[[TickRecord], bool]) -> int | None:
        return next((r.tick for r in self.records[since:] if cond(r)), None)

    def saturation_streak_tick(self, since: int) -> int | None:
        """The tick in which some joint's commanded torque has been at the saturation level for
        `torque_saturation_ticks` ticks in a row (measured from the records, not from safety)."""
        cfg = self.robot.safety
        sat = np.array([self.robot.limits[j].effort for j in self.driver.joint_names]) * cfg.torque_saturation_fraction
        streak = np.zeros(len(sat), dtype=int)
        for r in self.records:
            if r.tau is None:
                streak[:] = 0
                continue
            streak = np.where(np.abs(r.tau) >= sat, streak + 1, 0)
            if r.tick >= since and streak.max() >= cfg.torque_saturation_ticks:
                return r.tick
        return None


def fmt(x: float) -> str:
    """A number as the safety log line writes it."""
    return f"{x:.4g}" if math.isfinite(x) else str(x)

"""A whole daemon run against the in-process MuJoCo robot: the operator script an engineer
would follow (stand up on the hoist, lower, walk), with a summary from ground truth."""
from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np

from pimd.clock import LockstepClock, RealtimeClock
from pimd.drivers.emulated import EmulatedDriver
from pimd.drivers.emulator import Emulator, EmulatorConfig
from pimd.heights import GroundTruthHeights
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.robot_config import RobotConfig
from pimd.runtime import Policy
from pimd.summary import summarize
from pimd.terrain import Terrain

PASSIVE_S = 0.5  # hang limp on the hoist this long before standing up
WALK_AFTER_RELEASE_S = 0.5


@dataclass
class Operator:
    """Scripted operator: stand after PASSIVE_S, walk once the hoist has let go."""

    emulator: Emulator
    walk: bool = True  # False: only watch the hoist, a Sequence gives the requests
    released_at: float | None = None

    def __call__(self, loop: ControlLoop) -> None:
        t = loop.clock.now() - loop.started_at
        mode = loop.modes.mode
        if self.walk and mode == Mode.PASSIVE and t >= PASSIVE_S and not loop.modes.history:
            loop.request("stand")
        if self.released_at is None and not self.emulator.hoist.attached:
            self.released_at = t
        if (self.walk and mode == Mode.HOLD and self.released_at is not None
                and t - self.released_at >= WALK_AFTER_RELEASE_S):
            loop.request("walk")


class GroundTruthLog:
    """What really happened to the emulated robot, for the summary."""

    def __init__(self, emulator: Emulator, fall_height: float, fall_tilt: float):
        self.emu = emulator
        self.fall_height, self.fall_tilt = fall_height, fall_tilt
        self.start_x = float(emulator.base_pos[0])
        self.height_min = float("inf")
        self.fell = False

    def __call__(self, loop: ControlLoop) -> None:
        if self.emu.hoist.attached:
            return
        h = self.emu.base_height_above_terrain()
        self.height_min = min(self.height_min, h)
        if h < self.fall_height or self.emu.tilt() > self.fall_tilt:
            self.fell = True


def build_emulated_loop(robot: RobotConfig, terrain: Terrain, policy: Policy, *, realtime: bool = False,
                        emulator_cfg: EmulatorConfig | None = None) -> tuple[ControlLoop, Emulator]:
    emu = Emulator(robot, terrain, emulator_cfg)
    period = policy.contract.dt
    clock = RealtimeClock(period, emu.step_tick) if realtime else LockstepClock(period, emu.step_tick)
    heights = None
    if policy.contract.heights is not None:
        heights = GroundTruthHeights(terrain, policy.contract.heights, lambda: (emu.base_pos, emu.base_quat))
    return ControlLoop(robot, EmulatedDriver(emu), policy, clock, heights), emu


def run_emulated(robot: RobotConfig, terrain: Terrain, policy: Policy, duration_s: float, *,
                 velocity: tuple[float, float, float] = (0.0, 0.0, 0.0), realtime: bool = False,
                 status=None, emulator_cfg: EmulatorConfig | None = None, sequence=None, services=None) -> dict:
    """`sequence` (a pimd.sequence.Sequence) replaces the default operator script; `services`
    (pimd.daemon_services.DaemonServices) runs after each tick."""
    loop, emu = build_emulated_loop(robot, terrain, policy, realtime=realtime, emulator_cfg=emulator_cfg)
    loop.set_velocity(*velocity)
    operator = Operator(emu, walk=sequence is None)
    truth = GroundTruthLog(emu, robot.safety.base_height_min, robot.safety.max_tilt_rad)

    def on_tick(lp: ControlLoop) -> None:
        operator(lp)
        if sequence is not None:
            sequence(lp)
        truth(lp)
        if status is not None:
            status(lp, emu)

    ticks = int(round(duration_s / policy.contract.dt))
    asyncio.run(loop.run(ticks, on_tick))
    return summary(loop, emu, terrain, truth, operator)


def summary(loop: ControlLoop, emu: Emulator, terrain: Terrain, truth: GroundTruthLog, operator: Operator) -> dict:
    return summarize(loop, terrain.name, fell=truth.fell,
                     base_height_min=None if np.isinf(truth.height_min) else round(truth.height_min, 4),
                     distance_x=round(float(emu.base_pos[0]) - truth.start_x, 4),
                     hoist_released_s=operator.released_at, transport=None)

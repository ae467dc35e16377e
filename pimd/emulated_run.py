"""A whole daemon run against the in-process MuJoCo robot: the operator script an engineer
would follow (stand up on the hoist, lower, walk), with a summary from ground truth."""
from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pimd.clock import LockstepClock, RealtimeClock, settle_memory
from pimd.drivers.emulated import EmulatedDriver
from pimd.drivers.emulator import Emulator, EmulatorConfig
from pimd.heights import GroundTruthHeights
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.operator_commands import VelocityLimits
from pimd.robot_config import RobotConfig
from pimd.runtime import Policy
from pimd.summary import summarize
from pimd.errors import PimdError
from pimd.perception.pipeline import PerceptionPipeline
from pimd.perception.scripted_motion import hall
from pimd.terrain import Terrain

PASSIVE_S = 0.5  # hang limp on the hoist this long before standing up
WALK_AFTER_RELEASE_S = 0.5


@dataclass
class Operator:
    """Scripted operator: stand after PASSIVE_S, walk once the hoist has let go and the policy's
    terrain heights are usable."""

    emulator: Emulator
    walk: bool = True  # False: only watch the hoist, a Sequence gives the requests
    released_at: float | None = None
    asked_walk: bool = False  # once: a refused request (latched trip) is the operator's to resolve

    def __call__(self, loop: ControlLoop) -> None:
        t = loop.clock.now() - loop.started_at
        mode = loop.modes.mode
        if self.walk and mode == Mode.PASSIVE and t >= PASSIVE_S and not loop.modes.history:
            loop.request("stand")
        if self.released_at is None and not self.emulator.hoist.attached:
            self.released_at = t
        if (self.walk and not self.asked_walk and mode == Mode.HOLD and self.released_at is not None
                and t - self.released_at >= WALK_AFTER_RELEASE_S and loop.heights_ready):
            self.asked_walk = True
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
                        emulator_cfg: EmulatorConfig | None = None, heights: str = "perception",
                        velocity_limits: VelocityLimits | None = None,
                        world_model: str | Path | None = None) -> tuple[ControlLoop, Emulator]:
    """`heights` for a perceptive policy: "perception" (the default: simulated Mid-360,
    KISS-ICP, elevation map, in lockstep; exact heights when the robot config has no LiDAR)
    or "ground-truth" (exact terrain heights, an emulation option). `world_model`: another MJCF
    as the emulated robot (joints, actuators and base body matched by name); the daemon keeps
    the robot config's model for its own kinematics."""
    if heights not in ("perception", "ground-truth"):
        raise PimdError(f"heights: unknown source '{heights}' (perception or ground-truth)")
    grid = policy.contract.heights
    perceive = grid is not None and heights == "perception" and robot.lidar is not None
    if perceive and realtime:
        raise PimdError("--realtime with in-process perception would run KISS-ICP inside the tick's wait: "
                        "use --heights ground-truth")
    # LiDAR odometry needs walls to see motion along a floor plane and a few boxes
    emu = Emulator(robot, hall(terrain) if perceive else terrain, paced_like_training(policy, emulator_cfg),
                   model_path=world_model)
    driver = EmulatedDriver(emu)
    period = policy.contract.dt
    source = None
    advance = emu.step_tick
    loop: ControlLoop | None = None
    if perceive:
        source = PerceptionPipeline.lockstep(robot, grid, emu, joint_names=driver.joint_names)

        def advance() -> None:  # perception between ticks, never inside one
            emu.step_tick()
            if loop.state is not None:  # the joints the loop measured: the LiDAR's mount moves with them
                source.set_joints(loop.state.q)
            source.step()
    elif grid is not None:
        source = GroundTruthHeights(terrain, grid, emu.base_pose_views)
    clock = RealtimeClock(period, advance) if realtime else LockstepClock(period, advance)
    loop = ControlLoop(robot, driver, policy, clock, source, velocity_limits)
    return loop, emu


def paced_like_training(policy: Policy, cfg: EmulatorConfig | None) -> EmulatorConfig:
    """A tick is the policy's dt of robot time, as on the robot; by default in the contract's
    decimation physics steps of dt / decimation, the split training used."""
    c = policy.contract
    if cfg is None:
        return EmulatorConfig(physics_dt=c.dt / c.decimation, decimation=c.decimation)
    period = cfg.physics_dt * cfg.decimation
    if not math.isclose(period, c.dt, rel_tol=1e-9):
        raise PimdError(f"emulator: {cfg.decimation} physics steps of {cfg.physics_dt:g} s make a {period:g} s tick, "
                        f"the policy's period (contract dt) is {c.dt:g} s")
    return cfg


def run_emulated(robot: RobotConfig, terrain: Terrain, policy: Policy, duration_s: float, *,
                 velocity: tuple[float, float, float] = (0.0, 0.0, 0.0), realtime: bool = False,
                 status=None, emulator_cfg: EmulatorConfig | None = None, sequence=None, services=None,
                 heights: str = "perception", world_model: str | Path | None = None) -> dict:
    """`sequence` (a pimd.sequence.Sequence) replaces the default operator script; `services`
    (pimd.daemon_services.DaemonServices) runs after each tick."""
    limits = services.cfg.operator.limits if services is not None else None  # the bus's, as on the robot
    loop, emu = build_emulated_loop(robot, terrain, policy, realtime=realtime, emulator_cfg=emulator_cfg,
                                    heights=heights, velocity_limits=limits, world_model=world_model)
    loop.set_velocity(*velocity)
    operator = Operator(emu, walk=sequence is None)
    truth = GroundTruthLog(emu, robot.safety.base_height_min, robot.safety.max_tilt_rad)

    def on_tick(lp: ControlLoop) -> None:
        operator(lp)
        if sequence is not None:
            sequence(lp)
        if services is not None:  # operator bus, recording, systemd notify: as on the robot
            services.on_tick(lp)
        truth(lp)
        if status is not None:
            status(lp, emu)

    ticks = int(round(duration_s / policy.contract.dt))
    if realtime:
        settle_memory()
    try:
        asyncio.run(loop.run(ticks, on_tick))
    finally:
        if hasattr(loop.heights, "close"):
            loop.heights.close()
    return summary(loop, emu, terrain, truth, operator)


def summary(loop: ControlLoop, emu: Emulator, terrain: Terrain, truth: GroundTruthLog, operator: Operator) -> dict:
    return summarize(loop, terrain.name, fell=truth.fell,
                     base_height_min=None if np.isinf(truth.height_min) else round(truth.height_min, 4),
                     distance_x=round(float(emu.base_pos[0]) - truth.start_x, 4),
                     hoist_released_s=None if operator.released_at is None else round(operator.released_at, 3),
                     transport=None)

"""A daemon run against a robot over its wire protocol: the real robot, or pimd-emulate."""
from __future__ import annotations

import asyncio
import importlib
import json
import logging
from pathlib import Path

from pimd.clock import RealtimeClock, settle_memory
from pimd.drivers.base import Driver
from pimd.errors import PimdError
from pimd.input_files import read_text
from pimd.loop import ControlLoop
from pimd.perception.mid360 import Mid360Config
from pimd.perception.pipeline import PerceptionPipeline
from pimd.robot_config import RobotConfig
from pimd.runtime import Policy
from pimd.scheduling import LoopScheduling, apply, other_threads
from pimd.summary import summarize
from pimd.takeover import TakeoverGuard
from pimd.typed_config import from_dict

log = logging.getLogger("pimd.hardware")

# robot -> transport -> "module:factory"; factory(robot_cfg, endpoints: dict | None) -> Driver.
# endpoints None: the robot config's own transport settings (the real robot).
DRIVERS = {
    "h1": {"zenoh": "pimd.drivers.h1.driver:make_driver"},
    "gr1": {"fsa-udp": "pimd.drivers.gr1.driver:make_fsa_driver", "can": "pimd.drivers.gr1.driver:make_can_driver"},
}


def read_endpoints(path: str | Path, robot: RobotConfig) -> dict:
    path = Path(path)
    if path.is_dir():
        raise PimdError(f"{path}: is a folder, not an endpoints file (pimd-emulate --write-endpoints FILE writes one)")
    text = read_text(path, "endpoints file", PimdError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise PimdError(f"{path}: endpoints file is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise PimdError(f"{path}: endpoints file holds a JSON {type(data).__name__}, expected an object")
    if "transport" not in data:
        raise PimdError(f"{path}: endpoints file has no field 'transport'")
    if data.get("robot") != robot.robot:
        raise PimdError(f"{path}: field 'robot': endpoints are for '{data.get('robot')}', not '{robot.robot}'")
    if "variant" in data and data["variant"] != robot.variant:  # efforts and ankle geometry differ
        raise PimdError(f"{path}: field 'variant': the emulator serves {robot.robot} {data['variant']}, "
                        f"this config is {robot.variant} (--variant)")
    return data


def lidar_endpoints(endpoints: dict | None) -> Mid360Config:
    """The Mid-360's network settings: the endpoints file's 'lidar' object (Mid360Config
    fields), else the defaults."""
    lidar = (endpoints or {}).get("lidar")
    if lidar is None:
        return Mid360Config()
    if not isinstance(lidar, dict):
        raise PimdError(f"endpoints file: field 'lidar' must be an object, got {type(lidar).__name__}")
    return from_dict(Mid360Config, lidar, "endpoints file: lidar")


def make_driver(robot: RobotConfig, endpoints: dict | None, transport: str | None) -> Driver:
    known = DRIVERS[robot.robot]
    served = (endpoints or {}).get("transport")
    if served and transport and served != transport:
        raise PimdError(f"--transport {transport}: the endpoints file serves '{served}'")
    transport = served or transport or next(iter(known))
    if transport not in known:
        raise PimdError(f"unknown transport '{transport}' for {robot.robot} (known: {', '.join(known)})")
    module, factory = known[transport].split(":")
    # the 'lidar' object is the perception process's (lidar_endpoints), 'variant' read_endpoints' check
    own = None if endpoints is None else {k: v for k, v in endpoints.items() if k not in ("lidar", "variant")}
    return getattr(importlib.import_module(module), factory)(robot, own)


def run_hardware(robot: RobotConfig, policy: Policy, duration_s: float | None, *, endpoints: str | None,
                 transport: str | None, velocity=(0.0, 0.0, 0.0), sequence=None, status=None,
                 services=None) -> dict:
    grid = policy.contract.heights
    if grid is not None and robot.lidar is None:
        raise PimdError(f"{policy.path}: the policy needs terrain heights, and {robot.source} has no 'lidar' mount")
    eps = read_endpoints(endpoints, robot) if endpoints else None
    lidar_cfg = lidar_endpoints(eps) if grid is not None else None
    driver = make_driver(robot, eps, transport)
    # the perception process beside the loop (Mid-360 over UDP, KISS-ICP, elevation map)
    perception = (PerceptionPipeline.wire(robot, grid, driver_cfg=lidar_cfg, joint_names=driver.joint_names)
                  if grid is not None else None)
    try:  # the perception process is closed whatever happens from here (a loop refusing its settings too)
        limits = services.cfg.operator.limits if services is not None else None  # the bus's, for every source
        loop = ControlLoop(robot, driver, policy, RealtimeClock(policy.contract.dt), perception, limits)
        loop.set_velocity(*velocity)
        takeover = TakeoverGuard(robot.robot)  # a restart after a run that left the robot up begins in damp
        takeover.apply(loop)

        loop_sched = LoopScheduling.current()  # this thread's: the loop's

        def on_tick(lp: ControlLoop) -> None:
            if lp.ticks == 1:  # the driver has started its receiving threads (zenoh's, the CAN reader); no deadline yet
                threads = other_threads()
                got = apply(robot.scheduling.receivers, f"receivers ({len(threads)} threads)", loop_sched, threads)
                log.info("the driver's %d receiving threads run at %s", len(threads), got)
            if perception is not None and lp.state is not None:  # the LiDAR's mount moves with the joints
                perception.set_joints(lp.state.q)
            if sequence is not None:
                sequence(lp)
            if services is not None:
                services.on_tick(lp)
            if status is not None:
                status(lp)
            takeover.track(lp.modes.mode)  # last: the requests this tick's services applied count too

        ticks = None if duration_s is None else int(round(duration_s / policy.contract.dt))
        settle_memory()
        asyncio.run(loop.run(ticks, on_tick))
        return summarize(loop, None, transport=(eps or {}).get("transport") or transport, hoist_released_s=None)
    finally:  # after the summary: the perception process's figures are read from it
        if perception is not None:
            perception.close()

"""The emulator's second face: a separate process that behaves like the robot on loopback.

A WireFace serves one robot protocol (H1 zenoh CDR, GR-1 FSA over UDP, CAN over slcan);
this runner paces the MuJoCo robot in real time, applies the newest command the face
received and hands the face each new state."""
from __future__ import annotations

import json
import logging
import threading
import time
from abc import ABC, abstractmethod
from pathlib import Path

from pimd.drivers.base import JointCommand, RobotState
from pimd.drivers.emulator import Emulator

log = logging.getLogger("pimd.emulate")


class WireFace(ABC):
    """One robot wire protocol, served for the emulated robot."""

    @abstractmethod
    def open(self) -> dict:
        """Start serving; return the connection settings a driver needs (the endpoints file)."""

    @abstractmethod
    def publish(self, state: RobotState) -> None:
        """The robot's newest state (hardware order, joint space)."""

    @abstractmethod
    def poll(self) -> JointCommand | None:
        """The newest command received since the last call (hardware order), or None."""

    def stats(self) -> dict:
        return {}

    def close(self) -> None:
        pass


def write_endpoints(path: str | Path, robot: str, transport: str, endpoints: dict, variant: str | None = None) -> None:
    """Written atomically, so a driver polling for the file never reads half of it. `variant`: the
    emulated hardware variant (GR-1 T1/T2), which the daemon's config must match."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps({"robot": robot, "variant": variant, "transport": transport, **endpoints}, indent=2))
    tmp.replace(path)


def serve(emulator: Emulator, face: WireFace, duration_s: float, steps_per_publish: int = 2,
          stop: threading.Event | None = None, lidar=None) -> dict:
    """Run the robot in real time for `duration_s` (or until `stop`); returns the face's stats
    and ground truth. `lidar` (a LidarFace, opened) scans and sends after each step."""
    stop = stop or threading.Event()
    dt = emulator.cfg.physics_dt * steps_per_publish
    deadline = time.monotonic()
    end = deadline + duration_s
    commands = late = 0
    start_x = float(emulator.base_pos[0])
    min_height = float("inf")
    max_tilt = 0.0
    try:
        while time.monotonic() < end and not stop.is_set():
            cmd = face.poll()
            if cmd is not None:
                emulator.apply(cmd)
                commands += 1
            emulator.step(steps_per_publish)
            face.publish(emulator.state(time.monotonic()))
            if lidar is not None:
                lidar.tick()
            if not emulator.hoist.attached:
                min_height = min(min_height, emulator.base_height_above_terrain())
                max_tilt = max(max_tilt, emulator.tilt())
            deadline += dt
            pause = deadline - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            elif pause < -0.1:  # far behind (machine busy): drop the debt instead of racing
                late += 1
                deadline = time.monotonic()
    finally:
        face.close()
        if lidar is not None:
            lidar.close()
    return {
        "commands": commands,
        "late": late,
        "sim_time_s": round(emulator.time, 3),
        "hoist_attached": emulator.hoist.attached,
        "base_height_min": None if min_height == float("inf") else round(min_height, 4),
        "max_tilt": round(max_tilt, 4),
        "distance_x": round(float(emulator.base_pos[0]) - start_x, 4),
        **face.stats(),
        **(lidar.stats() if lidar is not None else {}),
    }

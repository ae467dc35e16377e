"""Safety monitors. Each check returns Trips; the strongest reaction is latched until an
explicit operator reset. Nothing here raises: bad values are what it exists to catch."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from pimd.robot_config import RobotConfig

log = logging.getLogger("pimd.safety")


class Reaction(IntEnum):
    WARN = 0
    STOP = 1  # zero velocity command, hold the pose
    DAMP = 2  # kp = 0, kd > 0 on every joint


@dataclass(frozen=True)
class Trip:
    monitor: str
    value: float
    threshold: float
    reaction: Reaction
    tick: int

    def __str__(self) -> str:
        return (f"safety trip '{self.monitor}': value {self.value:.4g} vs threshold {self.threshold:.4g} "
                f"-> {self.reaction.name.lower()} (tick {self.tick})")


class Safety:
    def __init__(self, robot: RobotConfig):
        self.cfg = robot.safety
        self.latched: Trip | None = None
        self.trips: list[Trip] = []
        self._last_state_stamp: float | None = None

    # --- checks -----------------------------------------------------------------
    def check_state_age(self, now: float, stamp: float | None, tick: int) -> None:
        """`stamp` is the newest state's arrival time, None if none ever arrived."""
        if stamp is None:
            return
        age = now - stamp
        if age > self.cfg.state_timeout_s:
            self.trip("state_stale", age, self.cfg.state_timeout_s, Reaction.DAMP, tick)

    def check_finite(self, name: str, values: np.ndarray, tick: int) -> bool:
        if np.isfinite(values).all():
            return True
        bad = int(np.count_nonzero(~np.isfinite(values)))
        self.trip(f"nan_{name}", bad, 0, Reaction.DAMP, tick)
        return False

    def check_tilt(self, gravity_base: np.ndarray, tick: int) -> float:
        tilt = float(np.arccos(np.clip(-gravity_base[2], -1.0, 1.0)))
        if tilt > self.cfg.max_tilt_rad:
            self.trip("fall_tilt", tilt, self.cfg.max_tilt_rad, Reaction.DAMP, tick)
        return tilt

    # --- latching ---------------------------------------------------------------
    def trip(self, monitor: str, value: float, threshold: float, reaction: Reaction, tick: int) -> None:
        t = Trip(monitor, float(value), float(threshold), reaction, tick)
        if self.latched is not None and self.latched.monitor == monitor:
            return  # already latched for this cause; do not flood the log
        if reaction == Reaction.WARN:
            log.warning("%s", t)
            return
        if self.latched is None or reaction > self.latched.reaction:
            self.latched = t
            self.trips.append(t)
            log.error("%s", t)

    @property
    def reaction(self) -> Reaction | None:
        return None if self.latched is None else self.latched.reaction

    def reset(self) -> None:
        """Explicit operator reset: the only way out of a latched trip."""
        if self.latched is not None:
            log.warning("safety reset by operator (was: %s)", self.latched)
        self.latched = None

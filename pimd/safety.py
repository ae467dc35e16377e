"""Safety monitors. Each check returns Trips; the strongest reaction is latched until an
explicit operator reset. Nothing here raises: bad values are what it exists to catch."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from pimd.drivers.base import Fault
from pimd.robot_config import RobotConfig

log = logging.getLogger("pimd.safety")

# Driver fault kinds after which the robot no longer follows commands: damp at once. Any other
# kind (one bad packet, one lost reply) is a warning. "stale" is not here: the loop's own
# state-age check trips on it, and only once a state has arrived (take-over waits for one).
UNCONTROLLED_FAULT_KINDS = frozenset({"bus_error", "timeout_streak"})
FAULT_WARN_EVERY_TICKS = 50  # a repeating fault is logged at most this often per source and kind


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
        self._fault_log: dict[tuple[str, str], list[int]] = {}  # (source, kind) -> [tick logged, not logged since]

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

    def driver_fault(self, fault: Fault, tick: int) -> None:
        """A fault the driver reported: damp for UNCONTROLLED_FAULT_KINDS, else a warning."""
        if fault.kind in UNCONTROLLED_FAULT_KINDS:
            self.trip(f"driver_{fault.kind}:{fault.source}", fault.value, 0, Reaction.DAMP, tick)
        entry = self._fault_log.setdefault((fault.source, fault.kind), [tick - FAULT_WARN_EVERY_TICKS, 0])
        if tick - entry[0] < FAULT_WARN_EVERY_TICKS:
            entry[1] += 1
            return
        more = f" ({entry[1]} more since tick {entry[0]})" if entry[1] else ""
        log.warning("driver fault %s/%s value %.4g at tick %d: %s%s", fault.source, fault.kind, fault.value, tick,
                    fault.message, more)
        entry[0], entry[1] = tick, 0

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

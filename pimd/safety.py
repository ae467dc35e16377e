"""Safety monitors. Each check returns Trips; the strongest reaction is latched until an
explicit operator reset. Nothing here raises: bad values are what it exists to catch."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from pimd.drivers.base import Fault, JointCommand
from pimd.robot_config import RobotConfig
from pimd.tick_kernels import QUAT_NORM_TOL, torque_streaks

log = logging.getLogger("pimd.safety")

# Driver fault kinds after which the robot no longer follows commands: damp at once. Any other
# kind (one bad packet, one lost reply) is a warning. "stale" is not here: the loop's own
# state-age check trips on it, and only once a state has arrived (take-over waits for one).
# error_code: an actuator stopped; beyond_limits: a joint past its limits that the state cannot show
# (GR-1's ankles are reported inside their workspace)
UNCONTROLLED_FAULT_KINDS = frozenset({"bus_error", "timeout_streak", "error_code", "beyond_limits"})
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


REACTIONS = {"warn": Reaction.WARN, "stop": Reaction.STOP, "damp": Reaction.DAMP}


class Safety:
    def __init__(self, robot: RobotConfig, hardware: tuple[str, ...] | None = None):
        self.cfg = robot.safety
        self.cfg.check_reactions(robot.source or "robot config")  # a config built in code too
        hardware = hardware or robot.joint_names
        self.names = hardware
        lim = [robot.limits[j] for j in hardware]
        m = self.cfg.joint_limit_margin
        self.q_low = np.array([x.lower - m for x in lim])
        self.q_high = np.array([x.upper + m for x in lim])
        self.dq_max = np.array([x.velocity for x in lim]) * self.cfg.joint_velocity_factor
        self.tau_sat = np.array([x.effort for x in lim]) * self.cfg.torque_saturation_fraction
        self.sat_streak = np.zeros(len(hardware), dtype=np.int64)
        self.latched: Trip | None = None
        self.trips: list[Trip] = []  # every cause, in order, for the summary
        self._tripped: set[str] = set()  # causes seen since the last reset
        self._warned: dict[str, int] = {}  # WARN monitor -> tick last logged
        self._late = np.zeros(self.cfg.overrun_window_ticks, dtype=np.int64)  # ring: 1 where a tick woke late
        self._late_i = self._late_count = self._overruns_seen = 0
        self._velocity_streak = 0  # ticks the odometry's velocity has been off the legs'
        # kind -> [tick logged, faults not logged since, their sources]: a robot that drops off the network
        # faults on every actuator at once, and that is one line a second, not one per actuator
        self._fault_log: dict[str, list] = {}

    # --- checks -----------------------------------------------------------------
    def check_state_age(self, now: float, stamp: float | None, tick: int) -> None:
        """`stamp` is the newest state's arrival time, None if none ever arrived."""
        if stamp is None:
            return
        age = now - stamp
        if age > self.cfg.state_timeout_s:
            self.trip("state_stale", age, self.cfg.state_timeout_s, self.reaction_of("state_stale"), tick)

    def check_finite(self, name: str, values: np.ndarray, tick: int, monitor: str = "nan") -> bool:
        """A trip 'nan_<name>' (the count of non-finite values) with `monitor`'s reaction."""
        finite = np.isfinite(values)
        if finite.all():
            return True
        self.trip(f"nan_{name}", int(finite.size - np.count_nonzero(finite)), 0, self.reaction_of(monitor), tick)
        return False

    def check_shape(self, name: str, values, shape: tuple[int, ...], tick: int, monitor: str = "malformed") -> bool:
        """A trip 'malformed_<name>' (the values' size against the expected one) with `monitor`'s
        reaction when `values` is not an array of `shape`: the compiled tick steps would read or
        write past its end."""
        got = getattr(values, "shape", None)
        if got == shape:
            return True
        self.trip(f"malformed_{name}", float(np.size(values)), float(np.prod(shape)), self.reaction_of(monitor), tick)
        return False

    def check_unit_quaternion(self, quat: np.ndarray, tick: int) -> None:
        """The base orientation's norm within QUAT_NORM_TOL of 1 (scan_state's test): a zero quaternion
        reads as upright."""
        norm = float(np.linalg.norm(quat))
        if not abs(norm - 1.0) <= QUAT_NORM_TOL:
            self.trip("malformed_imu_quat_norm", norm, 1.0, self.reaction_of("malformed"), tick)

    def check_tilt(self, tilt_rad: float, tick: int) -> None:
        """`tilt_rad`: angle between the base's z axis and up (tick_kernels.scan_state gives it)."""
        if tilt_rad > self.cfg.max_tilt_rad:
            self.trip("fall_tilt", tilt_rad, self.cfg.max_tilt_rad, self.reaction_of("fall_tilt"), tick)

    def report_joints(self, i: int, j: int, q: np.ndarray, dq: np.ndarray, tick: int) -> None:
        """Trips for joint i past its position limits (hard limit + margin) and joint j past its
        velocity limit, as tick_kernels.scan_state finds them (-1: none)."""
        if i >= 0:
            self.trip(f"joint_limit:{self.names[i]}", float(q[i]), float(self.q_high[i] if q[i] > self.q_high[i] else self.q_low[i]),
                      self.reaction_of("joint_limit"), tick)
        if j >= 0:
            self.trip(f"joint_velocity:{self.names[j]}", float(dq[j]), float(self.dq_max[j]), self.reaction_of("joint_velocity"), tick)

    def check_torque(self, cmd: JointCommand, q: np.ndarray, dq: np.ndarray, tick: int) -> None:
        """The command's torque under the motors' PD law at the measured state, at the effort
        limit for torque_saturation_ticks ticks in a row."""
        i = torque_streaks(cmd.q, q, cmd.kp, cmd.dq, dq, cmd.kd, cmd.tau_ff, self.tau_sat, self.sat_streak)
        if self.sat_streak[i] >= self.cfg.torque_saturation_ticks:
            self.trip(f"torque_saturation:{self.names[i]}", float(self.sat_streak[i]), self.cfg.torque_saturation_ticks,
                      self.reaction_of("torque_saturation"), tick)

    def check_base_height(self, height: float, tick: int) -> None:
        if height < self.cfg.base_height_min:
            self.trip("base_height", height, self.cfg.base_height_min, self.reaction_of("base_height"), tick)

    def check_heights(self, age_s: float, valid_fraction: float, pose_jump_m: float, tick: int) -> None:
        """Written so that a NaN trips too, and an age more negative than the limit (a source whose
        clock is not the loop's; a frame stamped a little after the tick's time is not that)."""
        if not -self.cfg.perception_max_age_s <= age_s <= self.cfg.perception_max_age_s:
            self.trip("perception_stale", age_s, self.cfg.perception_max_age_s, self.reaction_of("perception_stale"), tick)
        if not valid_fraction >= self.cfg.perception_min_valid:
            self.trip("perception_invalid", valid_fraction, self.cfg.perception_min_valid,
                      self.reaction_of("perception_invalid"), tick)
        if not pose_jump_m <= self.cfg.odometry_jump_m:
            self.trip("odometry_jump", pose_jump_m, self.cfg.odometry_jump_m, self.reaction_of("odometry_jump"), tick)

    def check_odometry_velocity(self, odometry_xy: tuple[float, float] | None, legs_xy: tuple[float, float],
                                tick: int) -> None:
        """The odometry's horizontal base velocity against the stance foot's (kinematics.StanceVelocity),
        both in the heading frame: apart by more than odometry_velocity_error_mps (or NaN) for
        odometry_velocity_ticks ticks in a row. None: a height source without odometry."""
        if odometry_xy is None:
            return
        cfg = self.cfg
        err = math.hypot(odometry_xy[0] - legs_xy[0], odometry_xy[1] - legs_xy[1])
        self._velocity_streak = 0 if err <= cfg.odometry_velocity_error_mps else self._velocity_streak + 1
        if self._velocity_streak >= cfg.odometry_velocity_ticks:
            self.trip("odometry_velocity", err, cfg.odometry_velocity_error_mps, self.reaction_of("odometry_velocity"),
                      tick)

    def check_overruns(self, streak: int, overruns: int, tick: int, idle_mode: str | None = None) -> None:
        """`streak`: the clock's late streak (a stall counts the slots it missed); `overruns`: its count of
        late wake-ups, of which the last overrun_window_ticks ticks may hold fewer than overrun_window_late.
        Call once a tick. `idle_mode` (passive, damp: nothing is commanded to move, so a late command
        changes nothing the robot does): logged, not latched; the window still counts, so a loop that is
        still late when a stand-up begins trips then."""
        cfg, window = self.cfg, self._late
        late = overruns != self._overruns_seen
        self._overruns_seen = overruns
        self._late_count += late - window[self._late_i]
        window[self._late_i] = late
        self._late_i = (self._late_i + 1) % len(window)
        for monitor, value, threshold in (("overrun_streak", streak, cfg.overrun_streak_ticks),
                                          ("overrun_window", self._late_count, cfg.overrun_window_late)):
            if value < threshold:
                continue
            if idle_mode is None:
                self.trip(monitor, value, threshold, self.reaction_of(monitor), tick)
            elif tick - self._warned.get(monitor, -FAULT_WARN_EVERY_TICKS) >= FAULT_WARN_EVERY_TICKS:
                self._warned[monitor] = tick
                log.warning("'%s' in %s: value %.4g vs threshold %.4g (tick %d), not latched: nothing is commanded "
                            "to move (checked again from the stand-up on)", monitor, idle_mode, value, threshold, tick)

    def check_heartbeat(self, age_s: float | None, tick: int) -> None:
        """`age_s`: time since the operator's last heartbeat, None while no operator is connected."""
        if age_s is not None and age_s > self.cfg.heartbeat_timeout_s:
            self.trip("heartbeat_lost", age_s, self.cfg.heartbeat_timeout_s, self.reaction_of("heartbeat_lost"), tick)

    def estop(self, source: str, tick: int) -> None:
        self.trip(f"estop:{source}", 1, 0, self.reaction_of("estop"), tick)

    def reaction_of(self, monitor: str) -> Reaction:
        return REACTIONS[self.cfg.reaction(monitor)]

    def driver_fault(self, fault: Fault, tick: int) -> None:
        """A fault the driver reported: damp for UNCONTROLLED_FAULT_KINDS (one trip per kind, naming the first
        source), else a warning; each kind is logged at most once every FAULT_WARN_EVERY_TICKS."""
        kind = fault.kind
        if kind in UNCONTROLLED_FAULT_KINDS and not any(m.startswith(f"driver_{kind}:") for m in self._tripped):
            self.trip(f"driver_{kind}:{fault.source}", fault.value, 0, self.reaction_of("driver_fault"), tick)
        entry = self._fault_log.setdefault(kind, [tick - FAULT_WARN_EVERY_TICKS, 0, set()])
        if tick - entry[0] < FAULT_WARN_EVERY_TICKS:
            entry[1] += 1
            entry[2].add(fault.source)
            return
        more = ""
        if entry[1]:
            others = sorted(entry[2])
            named = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
            more = f" ({entry[1]} more since tick {entry[0]}" + (f", from {named})" if others != [fault.source] else ")")
        log.warning("driver fault %s/%s value %.4g at tick %d: %s%s", fault.source, kind, fault.value, tick,
                    fault.message, more)
        entry[0], entry[1], entry[2] = tick, 0, set()

    # --- latching ---------------------------------------------------------------
    def trip(self, monitor: str, value: float, threshold: float, reaction: Reaction, tick: int) -> None:
        t = Trip(monitor, float(value), float(threshold), reaction, tick)
        if reaction == Reaction.WARN:
            last = self._warned.get(monitor)
            if last is None or tick - last >= FAULT_WARN_EVERY_TICKS:
                self._warned[monitor] = tick
                log.warning("%s", t)
            return
        if monitor in self._tripped:
            return  # latched already for this cause: one log line, not one per tick
        self._tripped.add(monitor)
        self.trips.append(t)
        log.error("%s", t)
        if self.latched is None or reaction > self.latched.reaction:
            self.latched = t

    @property
    def reaction(self) -> Reaction | None:
        return None if self.latched is None else self.latched.reaction

    def reset(self) -> None:
        """Explicit operator reset: the only way out of a latched trip."""
        if self.latched is not None:
            log.warning("safety reset by operator (was: %s)", self.latched)
        self.latched = None
        self._tripped.clear()
        self.sat_streak[:] = 0
        self._late[:] = 0  # the operator's call: the window starts afresh, a streak still late trips again
        self._late_count = self._velocity_streak = 0

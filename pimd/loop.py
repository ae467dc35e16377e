"""The 50 Hz control tick: read -> safety -> observe -> act -> targets -> write."""
from __future__ import annotations

import asyncio
import itertools
import logging
import signal
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pimd.drivers.base import Driver, JointCommand, RobotState
from pimd.heights import HeightEncoder, HeightSample
from pimd.kinematics import BaseHeight, StanceVelocity
from pimd.modes import Mode, ModeMachine
from pimd.observation import ActionMap, JointMap, Observer
from pimd.operator_commands import VelocityLimits
from pimd.robot_config import RobotConfig
from pimd.runtime import Policy
from pimd.safety import FAULT_WARN_EVERY_TICKS, Reaction, Safety
from pimd.tick_kernels import scan_state

log = logging.getLogger("pimd.loop")

UNGUARDED = (Mode.PASSIVE, Mode.DAMP)  # no joint, tilt or torque checks: nothing is commanded to move
OBSERVED = (Mode.HOLD, Mode.WALK)  # the policy observes (and the base height is checked)


class Clock(Protocol):
    period: float
    overruns: int
    late_streak: int

    def now(self) -> float: ...

    async def wait(self) -> None: ...


class HeightSource(Protocol):
    def sample(self) -> HeightSample: ...

    def stats(self) -> dict: ...


@dataclass
class TickTimes:
    """Per-tick compute time and the part of it spent in the network, seconds."""

    compute: list[float] = field(default_factory=list)
    inference: list[float] = field(default_factory=list)


class ControlLoop:
    def __init__(self, robot: RobotConfig, driver: Driver, policy: Policy, clock: Clock,
                 heights: HeightSource | None = None, velocity_limits: VelocityLimits | None = None):
        c = policy.contract
        c.check_against(robot, str(policy.path))
        if c.heights is not None and heights is None:
            raise ValueError("the policy needs heights but no height source was given")
        self.robot, self.driver, self.policy, self.clock, self.heights = robot, driver, policy, clock, heights
        self.contract = c
        hw = driver.joint_names
        self.policy_joints = JointMap(hw, c.joint_names)
        self.observer = Observer(c, self.policy_joints.idx)  # gathers the policy joints from the state
        self.actions = ActionMap(c, robot)
        self.modes = ModeMachine(robot, c, hw)
        self.safety = Safety(robot, hw)
        self.base_height = BaseHeight(robot, hw)
        self.stance_velocity = StanceVelocity(self.base_height, c.dt)
        self.command = np.zeros(3, dtype=np.float32)  # vx, vy, wz
        # every source's velocity within one envelope (the operator bus's limits): the robot's own remote
        # maps full stick to its own scales, e.g. H1's 1 m/s backward where the policy was trained to 0.5
        lim = velocity_limits or VelocityLimits()
        self._velocity_low = np.array([lim.vx[0], lim.vy[0], lim.wz[0]], dtype=np.float32)
        self._velocity_high = np.array([lim.vx[1], lim.vy[1], lim.wz[1]], dtype=np.float32)
        self._clamp_logged = -FAULT_WARN_EVERY_TICKS
        self._no_command = np.zeros(3, dtype=np.float32)  # what the policy sees while safety stops it
        self._encode_heights = HeightEncoder(c.heights) if c.heights is not None else None
        self.state: RobotState | None = None
        self.state_time: float | None = None
        self.gravity = np.array([0.0, 0.0, -1.0])  # the state's projected gravity (scan_state writes it)
        self._scan = [0.0, -1, -1]  # the state's tilt and joints past their limits (scan_state)
        # the sizes the tick's compiled steps refuse to work on otherwise: named when they do
        self._hw_shape = (len(hw),)
        self._action_shape = (len(c.joint_names),)
        self._heights_shape = (c.heights.size,) if c.heights is not None else None
        self._failures: dict[str, int] = {}  # unexpected errors (and failed damping writes) by type, since the start
        self.ticks = 0
        self.times = TickTimes()
        self.last_command: JointCommand | None = None
        self.last_heights: np.ndarray | None = None  # what the policy saw (recorder)
        # A perceptive policy walks only once its height source has given one usable sample;
        # until then (the map still building in hold: gravity alignment, first frames) a stale
        # or empty map is not a fault, and a walk request is refused.
        self.heights_ready = heights is None
        self._waiting_logged = -1e9
        self._walk_ticks = -1  # policy steps since walk started (the gait clock); -1: not walking
        self._clocked = c.gait_period is not None
        self.record_times = False  # benchmarks: keep per-tick compute times
        self.started_at = 0.0
        self.stop_requested = False

    # --- operator inputs --------------------------------------------------------
    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        """Clamped to the velocity limits (a NaN stays NaN: the observation check trips on it)."""
        self.command[:] = (vx, vy, wz)
        low, high = self._velocity_low, self._velocity_high
        if (self.command < low).any() or (self.command > high).any():
            if self.ticks - self._clamp_logged >= FAULT_WARN_EVERY_TICKS:
                self._clamp_logged = self.ticks
                log.warning("velocity command (%.3g, %.3g, %.3g) clamped to the limits vx [%g, %g], vy [%g, %g], "
                            "wz [%g, %g]", vx, vy, wz, low[0], high[0], low[1], high[1], low[2], high[2])
            np.clip(self.command, low, high, out=self.command)

    def request(self, name: str) -> bool:
        if name == "reset":
            cleared = self.safety.latched is not None
            self.safety.reset()
            return self.modes.request(name, self.clock.now()) or cleared
        if name in ("stand", "walk") and self.safety.latched is not None:
            log.warning("request '%s' refused: %s is latched until an operator reset", name, self.safety.latched.monitor)
            return False
        if name == "stand" and self.state is None:  # the ramp starts from the measured pose
            log.warning("request 'stand' refused: no state from the robot yet")
            return False
        if name == "walk" and not self.heights_ready:
            log.warning("request 'walk' refused: no usable terrain heights yet (the perception map is still building)")
            return False
        return self.modes.request(name, self.clock.now())

    # --- one tick ---------------------------------------------------------------
    def tick(self) -> None:
        t0 = time.perf_counter()
        now = self.clock.now()
        safety, ticks = self.safety, self.ticks
        state = self.driver.read()
        for fault in self.driver.poll_faults():
            safety.driver_fault(fault, ticks)
        if state is not None:
            self._take(state, now)
        safety.check_state_age(now, self.state_time, ticks)
        s = self.state
        if s is None:  # nothing from the robot yet: send nothing (take-over rule)
            self.ticks += 1
            return
        modes = self.modes
        mode = modes.mode
        if mode not in UNGUARDED:
            tilt, i_lim, i_vel = self._scan
            safety.check_tilt(tilt, ticks)
            safety.report_joints(i_lim, i_vel, s.q, s.dq, ticks)
            if mode in OBSERVED:  # on the hoist the feet may hang in the air
                safety.check_base_height(self.base_height(s.q, s.imu.quat), ticks)
                self.stance_velocity.update(s.imu.quat, ticks)
        clock = self.clock
        safety.check_overruns(clock.late_streak, clock.overruns, ticks, mode.value if mode in UNGUARDED else None)
        if safety.reaction == Reaction.DAMP and modes.mode != Mode.DAMP:
            modes.enter(Mode.DAMP, now, str(safety.latched))
        policy_q, t_inf = self._policy_step(s)
        cmd = modes.command(s.q, now, self.clock.period, policy_q)
        if modes.mode not in UNGUARDED:
            safety.check_torque(cmd, s.q, s.dq, ticks)
        self.driver.write(cmd)
        self.last_command = cmd
        self.ticks += 1
        # after the write, like a scripted request: a new mode starts from this tick's pose
        for kind, value in self.driver.poll_operator():
            if kind == "request":
                self.request(value)
            elif kind == "velocity":
                self.set_velocity(*value)
        if self.record_times:
            self.times.compute.append(time.perf_counter() - t0)
            self.times.inference.append(t_inf)

    def _take(self, s: RobotState, now: float) -> None:
        """Scan a new state (one compiled pass: finiteness, gravity, tilt, joint limits) and keep it
        if it is usable; else the named checks say which part is not, and the last one stays."""
        sf, imu = self.safety, s.imu
        ok, *scan = scan_state(s.q, s.dq, imu.quat, imu.gyro, sf.q_low, sf.q_high, sf.dq_max, self.gravity)
        if ok:
            self.state, self.state_time, self._scan = s, now, scan
            return
        ticks, parts = self.ticks, (("state_q", s.q, self._hw_shape), ("state_dq", s.dq, self._hw_shape),
                                    ("imu_quat", imu.quat, (4,)), ("imu_gyro", imu.gyro, (3,)))
        for name, values, shape in parts:
            if not (sf.check_shape(name, values, shape, ticks) and sf.check_finite(name, values, ticks)):
                return
        sf.check_unit_quaternion(imu.quat, ticks)

    def _policy_step(self, s: RobotState) -> tuple[np.ndarray | None, float]:
        """Observe in hold and walk (so the history is warm and checked before walking starts);
        infer in walk."""
        mode = self.modes.mode
        if mode not in OBSERVED:
            return None, 0.0
        safety, ticks = self.safety, self.ticks
        command = self.command if safety.reaction is None else self._no_command
        stepping = self.modes.policy_active  # walk, past its ramp to the policy's pose
        if not stepping:  # hold commands a pose, action 0: a walk after it must not see the old one
            self.observer.last_action[:] = 0.0
            self._walk_ticks = -1
        elif self._walk_ticks < 0:  # each walk starts the gait clock at phase 0 and the network's memory at zero
            self.policy.reset()
            self._walk_ticks = 0
        if self._clocked:  # phase 0 outside a walk's steps
            self.observer.set_phase(max(self._walk_ticks, 0) * self.contract.dt)
        if self._walk_ticks >= 0:
            self._walk_ticks += 1
        obs = self.observer.push(command, s.imu.gyro, self.gravity, s.q, s.dq)
        obs_ok = self.observer.finite or safety.check_finite("observation", obs, ticks)
        heights = None
        if self.heights is not None:
            h = self.heights.sample()
            heights = self._encode_heights(h.z, h.base_z)
            self.last_heights = heights
            finite = self._encode_heights.finite
            if not self.heights_ready:
                self._await_heights(h, finite)
            else:
                safety.check_heights(h.age_s, h.valid_fraction, h.pose_jump_m, ticks)
                safety.check_odometry_velocity(h.velocity_xy, self.stance_velocity.xy, ticks)
                if not finite:  # a broken height source: no step on it (a stop, as for stale heights)
                    obs_ok = (safety.check_shape("heights", h.z, self._heights_shape, ticks, "perception_invalid")
                              and safety.check_finite("heights", np.append(h.z, h.base_z), ticks, "perception_invalid"))
        if not stepping or not obs_ok:
            return None, 0.0
        t0 = time.perf_counter()
        raw = self.policy.act(obs, heights)
        t_inf = time.perf_counter() - t0
        targets = self.actions.targets(raw, record_into=self.observer.last_action)
        if targets is None and safety.check_shape("action", raw, self._action_shape, ticks):
            safety.check_finite("action", raw, ticks)
        return targets, t_inf

    def _await_heights(self, h: HeightSample, finite: bool) -> None:
        cfg, now = self.safety.cfg, self.clock.now()
        if finite and h.age_s <= cfg.perception_max_age_s and h.valid_fraction >= cfg.perception_min_valid:
            self.heights_ready = True
            log.info("terrain heights ready (age %.3f s, valid %.2f): walking allowed", h.age_s, h.valid_fraction)
            if h.assumed_fraction > 0.0:  # the operator's part: nothing on the robot can check that ground
                log.warning("%.0f %% of the terrain heights are the start-up footprint's assumed flat ground, not yet "
                            "seen by the LiDAR (its blind zone around the feet): start the robot on flat ground, with "
                            "no step within about 1.5 m", 100 * h.assumed_fraction)
        elif now - self._waiting_logged >= 5.0:
            self._waiting_logged = now
            log.warning("waiting for usable terrain heights (age %.3g s, valid %.2f): walk requests are refused",
                        h.age_s, h.valid_fraction)

    # --- running ----------------------------------------------------------------
    async def run(self, ticks: int | None, on_tick=None) -> None:
        """Run `ticks` ticks (None: until a stop signal); `on_tick(loop)` after each (scripts, status line). Never raises
        out of a tick: an unexpected error damps the robot and is logged."""
        self.driver.start()
        if self.ticks == 0:
            self._warm_up()
        self.started_at = self.clock.now()
        self.stop_requested = False
        stop_signals = _stop_on_signals(self)
        try:
            for _ in itertools.repeat(None) if ticks is None else range(ticks):
                if self.stop_requested:
                    log.warning("stop requested by signal: damping and exiting")
                    self.modes.enter(Mode.DAMP, self.clock.now(), "stop signal")
                    break
                ticked = self.ticks
                try:
                    self.tick()
                except Exception as e:  # last line of defence: the robot must not go limp
                    self._failed("control tick", e)
                    if self.ticks == ticked:
                        self.ticks += 1
                if on_tick is not None:  # also after a failed tick: the operator's bus, status and reset
                    try:
                        on_tick(self)
                    except Exception as e:
                        self._failed("after-tick work", e)
                try:
                    await self.clock.wait()
                except Exception as e:  # time no longer advances (the emulator's physics failed): end the run
                    self._failed("clock", e)
                    break
        finally:
            try:
                self.driver.stop()  # damping kept up by the driver, whatever ended the run
            except Exception as e:  # its exit damping may not have gone out: one damping command of our own
                self._failed("driver stop", e)
            finally:
                stop_signals()  # after: a second Ctrl-C must not cut the exit damping short

    def _warm_up(self) -> None:
        """The first state's compiled checks once on a made-up state, before the first deadline: numba's
        first call on an array imports numpy.ma (22-48 ms on this project's machine, longer with a busy
        disk), and the tick that met the first state came that late, in passive."""
        sf, up = self.safety, np.array([1.0, 0.0, 0.0, 0.0])
        scan_state(sf.q_low.copy(), np.zeros_like(sf.q_low), up, np.zeros(3), sf.q_low, sf.q_high, sf.dq_max,
                   np.zeros(3))

    def _failed(self, what: str, e: Exception) -> None:
        """An unexpected error: damp, trip once, and log the traceback once per error type (then one
        line every FAULT_WARN_EVERY_TICKS repeats), so that a fault that persists does not flood the log."""
        name = type(e).__name__
        n = self._failures[name] = self._failures.get(name, 0) + 1
        if n == 1:
            log.exception("%s failed", what)
        elif n % FAULT_WARN_EVERY_TICKS == 0:
            log.error("%s failed again (%d times): %s: %s", what, n, name, e)
        self.safety.trip(f"tick_exception:{name}", 1, 0, self.safety.reaction_of("tick_exception"), self.ticks)
        self.modes.enter(Mode.DAMP, self.clock.now(), f"{what} failed: {name}: {e}")
        if self.state is None:  # no robot heard yet: a command would take over one that never answered
            return
        try:
            self.driver.write(JointCommand.damping(len(self.driver.joint_names), self.robot.stand.damping_kd))
        except Exception as w:  # the driver's own stop() damps again at the end of the run
            key = f"write:{type(w).__name__}"
            if key not in self._failures:
                self._failures[key] = 1
                log.error("damping command not sent: %s: %s", type(w).__name__, w)


def _stop_on_signals(loop: ControlLoop):
    """SIGTERM (systemctl stop, kill) and SIGINT end the run through the normal exit path, so
    the driver damps the robot instead of the process dying mid-command. Returns the undo."""
    aio = asyncio.get_running_loop()

    def request_stop() -> None:
        loop.stop_requested = True

    installed = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            aio.add_signal_handler(sig, request_stop)
            installed.append(sig)
        except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
            pass
    return lambda: [aio.remove_signal_handler(sig) for sig in installed]

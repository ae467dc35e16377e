"""Fault injectors: thin wrappers around the loop's real parts (driver, policy, clock, height
source) that corrupt what passes through them while a fault is switched on. Off, they are
transparent. A test switches them between ticks (from `on_tick`), so the tick that follows
is the first one to see the fault."""
from __future__ import annotations

from typing import Callable

import numpy as np

from pimd.drivers.base import Driver, Fault, JointCommand, RobotState
from pimd.heights import HeightSample
from pimd.runtime import Policy

StateFault = Callable[[RobotState], RobotState | None]


class FaultyDriver(Driver):
    """`state_fault(state)` rewrites (or drops, returning None) every state read while set;
    `faults` are reported once by the next poll_faults; `fault_every_tick` on every poll
    while set; `operator` inputs are delivered once by the next poll_operator. `written` is
    the last command that reached the robot."""

    def __init__(self, inner: Driver):
        self.inner = inner
        self.joint_names = inner.joint_names
        self.state_fault: StateFault | None = None
        self.faults: list[Fault] = []
        self.fault_every_tick: Fault | None = None
        self.operator: list[tuple[str, object]] = []
        self.written: JointCommand | None = None

    def start(self) -> None:
        self.inner.start()

    def stop(self) -> None:
        self.inner.stop()

    def read(self) -> RobotState | None:
        s = self.inner.read()
        if s is None or self.state_fault is None:
            return s
        return self.state_fault(s)

    def write(self, cmd: JointCommand) -> None:
        self.written = cmd
        self.inner.write(cmd)

    def poll_faults(self) -> list[Fault]:
        out = self.inner.poll_faults() + self.faults
        self.faults = []
        if self.fault_every_tick is not None:
            out.append(self.fault_every_tick)
        return out

    def poll_operator(self) -> list[tuple[str, object]]:
        out = self.inner.poll_operator() + self.operator
        self.operator = []
        return out


def stale(_: RobotState) -> None:
    """The driver stops delivering: every read comes back empty."""
    return None


def set_joint(field: str, index: int | list[int], value: float) -> StateFault:
    """A state whose `field` ('q' or 'dq') holds `value` at `index` (a broken encoder, a
    corrupted packet); the arrays are copied, the driver's own are left alone."""

    def fault(s: RobotState) -> RobotState:
        arr = getattr(s, field).copy()
        arr[index] = value
        return RobotState(stamp=s.stamp, q=arr if field == "q" else s.q, dq=arr if field == "dq" else s.dq,
                          tau=s.tau, imu=s.imu, seq=s.seq)

    return fault


def set_imu(field: str, index: int, value: float) -> StateFault:
    """A state whose IMU `field` ('quat' or 'gyro') holds `value` at `index`."""

    def fault(s: RobotState) -> RobotState:
        arr = getattr(s.imu, field).copy()
        arr[index] = value
        imu = type(s.imu)(quat=arr if field == "quat" else s.imu.quat, gyro=arr if field == "gyro" else s.imu.gyro,
                          acc=s.imu.acc)
        return RobotState(stamp=s.stamp, q=s.q, dq=s.dq, tau=s.tau, imu=imu, seq=s.seq)

    return fault


class FaultyPolicy(Policy):
    """`action_fault(raw)` rewrites every action while set (a diverging or chattering network)."""

    def __init__(self, inner: Policy):
        super().__init__(inner.contract, inner.path, inner.backend)
        self.inner = inner
        self.action_fault: Callable[[np.ndarray], np.ndarray] | None = None
        self.calls = 0

    def act(self, obs_history: np.ndarray, heights: np.ndarray | None = None) -> np.ndarray:
        self.calls += 1
        raw = self.inner.act(obs_history, heights)
        return raw if self.action_fault is None else self.action_fault(raw)


class FaultyHeights:
    """`age_s` / `valid_fraction` / `pose_jump_m` / `z` / `velocity_xy` replace those of each sample
    while set (a stalled lidar, a mostly empty map, an odometry correction, a source of the wrong
    grid, an odometry sliding along)."""

    def __init__(self, inner):
        self.inner = inner
        self.age_s: float | None = None
        self.valid_fraction: float | None = None
        self.pose_jump_m: float | None = None
        self.z: np.ndarray | None = None
        self.velocity_xy: tuple[float, float] | None = None  # the odometry's (the inner source has none)

    def clear(self) -> None:
        self.age_s = self.valid_fraction = self.pose_jump_m = self.z = self.velocity_xy = None

    def stats(self) -> dict:
        return self.inner.stats()

    def sample(self) -> HeightSample:
        h = self.inner.sample()
        return HeightSample(z=h.z if self.z is None else self.z, base_z=h.base_z,
                            age_s=h.age_s if self.age_s is None else self.age_s,
                            valid_fraction=h.valid_fraction if self.valid_fraction is None else self.valid_fraction,
                            pose_jump_m=h.pose_jump_m if self.pose_jump_m is None else self.pose_jump_m,
                            velocity_xy=h.velocity_xy if self.velocity_xy is None else self.velocity_xy)


class FaultyClock:
    """A lockstep clock that reports every tick as late while `late` is set, or one in `late_every`
    (the late streak and overrun count grow as on a real clock that misses its deadlines)."""

    def __init__(self, inner):
        self.inner = inner
        self.period = inner.period
        self.late = False
        self.late_every = 0  # > 0: every this many waits one is late, the rest on time (never a streak)
        self.overruns = 0
        self.late_streak = 0
        self.late_max_s = 0.0
        self._waits = 0

    def now(self) -> float:
        return self.inner.now()

    async def wait(self) -> None:
        await self.inner.wait()
        self._waits += 1
        if self.late or (self.late_every and self._waits % self.late_every == 0):
            self.overruns += 1
            self.late_streak += 1
        else:
            self.late_streak = 0

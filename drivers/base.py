"""The one interface every robot adapter implements (ros2_control-style lifecycle).

Joint arrays are always in the driver's *hardware* order (``joint_names``); the daemon
maps them to policy order by name, never by index.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Fault:
    """A problem a driver saw (actuator error code, lost reply, bad packet...)."""

    source: str  # e.g. "fsa:l_knee_pitch", "h1:lowstate"
    kind: str  # e.g. "timeout", "error_code", "crc", "bus_error"
    value: float = 0.0
    message: str = ""


@dataclass(slots=True)  # slots: read several times per tick, built once per state
class ImuState:
    quat: np.ndarray  # (4,) w, x, y, z: base (pelvis) orientation in the world frame
    gyro: np.ndarray  # (3,) rad/s, base frame
    acc: np.ndarray  # (3,) m/s^2, base frame (specific force, +z up when standing)


@dataclass(slots=True)
class RobotState:
    stamp: float  # seconds, time.monotonic() of the host when the sample arrived
    q: np.ndarray  # (n,) rad, hardware order; float64 (the tick's compiled checks take that dtype)
    dq: np.ndarray  # (n,) rad/s
    tau: np.ndarray  # (n,) N*m, estimated
    imu: ImuState
    seq: int = 0  # source sequence number (tick counter), 0 when unknown


# No joint command value (rad, rad/s, N m, gains) is near this large; past it the wire formats overflow
# (float32 fields, positions in degrees), so a driver sends damping instead, as for NaN
COMMAND_VALUE_MAX = 1e6


@dataclass(slots=True)
class JointCommand:
    """Per-joint PD targets, applied by the motor as tau = kp(q-q_m) + kd(dq-dq_m) + tau_ff
    (float64 arrays, hardware order)."""

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray

    @classmethod
    def damping(cls, n: int, kd: np.ndarray | float) -> "JointCommand":
        z = np.zeros(n)
        return cls(q=z.copy(), dq=z.copy(), kp=z.copy(), kd=np.broadcast_to(kd, (n,)).astype(float), tau_ff=z.copy())

    @classmethod
    def zero_torque(cls, n: int) -> "JointCommand":
        return cls.damping(n, 0.0)


class CommandRows:
    """A command's five rows (in `order`) as one float64 (5, n) array, checked for what no driver may
    send: a row not of shape (n,), not numbers, NaN/Inf or past COMMAND_VALUE_MAX. One buffer, no
    temporaries: it runs on every tick's write."""

    def __init__(self, n: int, order: tuple[str, ...] = ("q", "dq", "kp", "kd", "tau_ff")):
        self.n, self.order = n, order
        self._rows = np.empty((len(order), n))
        self._abs = np.empty((len(order), n))

    def __call__(self, cmd: JointCommand) -> np.ndarray | None:
        """The rows (the buffer, valid until the next call), or None for a bad command."""
        rows = self._rows
        try:
            for i, name in enumerate(self.order):
                a = getattr(cmd, name)
                if np.shape(a) != (self.n,):
                    return None
                rows[i] = a
        except (ValueError, TypeError):  # not numbers
            return None
        return rows if np.abs(rows, out=self._abs).max() <= COMMAND_VALUE_MAX else None  # NaN compares False

    def shapes(self, cmd: JointCommand) -> list:
        """For the bad-command message."""
        return [getattr(getattr(cmd, name), "shape", type(getattr(cmd, name)).__name__) for name in self.order]


class Driver(ABC):
    """start -> (read, write)* -> stop. ``read`` never blocks for long; ``write`` never raises
    for a bad command (the daemon validates before writing)."""

    joint_names: tuple[str, ...]

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def stop(self) -> None:
        """Leave the robot safe (damping kept up where the transport allows) and release it."""

    @abstractmethod
    def read(self) -> RobotState | None:
        """The newest state, or None when nothing arrived since the last read."""

    @abstractmethod
    def write(self, cmd: JointCommand) -> None: ...

    def poll_faults(self) -> list[Fault]:
        """Faults seen since the last call (drained)."""
        return []

    def poll_operator(self) -> list[tuple[str, object]]:
        """Operator input the robot itself carries (a wireless remote), since the last call:
        ``("request", "stand")`` for a mode request, ``("velocity", (vx, vy, wz))`` for a new
        velocity command."""
        return []

    def stats(self) -> dict:
        """Counters for the summary (rejected packets, timeouts...)."""
        return {}

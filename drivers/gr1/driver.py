"""Fourier GR-1 driver: joint space in and out over FSA-UDP or MIT-mode CAN actuators.

RobotState and JointCommand are in hardware joint order with the ankles as (pitch, roll); the
actuators see motor space (see :mod:`motor_space`: positions by the closed chain's forward
solve, rates through J, torques through J^T; targets through the inverse, kp/kd passed to the
ankle motors unchanged, as Fourier does). Each ``read`` asks every actuator and the IMU for
its state and waits for the answers until ``reply_timeout_s``: at most that long, and the state
is fresh. An actuator (or the IMU) that misses ``loss_limit`` ticks in a row is reported as
``timeout_streak`` on every tick until it answers again; safety damps on that kind. A target
outside the ankle workspace is clamped and reported (``ankle_clamped``), never raised.

IMU: the robot's HiPNUC unit on its USB serial port (:mod:`imu_serial`; ``imu.kind: hipnuc``),
or pimd-emulate's UDP IMU (``kind: udp``). A port that does not open, or no sample within the
start-up tries, stops ``start`` with one line naming the device and what did arrive.
"""
from __future__ import annotations

import time
from typing import Protocol

import numpy as np

from pimd.drivers.base import COMMAND_VALUE_MAX, CommandRows, Driver, Fault, ImuState, JointCommand, RobotState
from pimd.drivers.gr1.ankle import AnkleGeometry
from pimd.drivers.gr1.can_transport import BusFactory, CanTransport
from pimd.drivers.gr1.config import ImuLinkConfig, load_can_config, load_fsa_config
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.fsa_transport import FsaTransport, MotorReadings
from pimd.drivers.gr1.imu import IMU_SOURCE, GR1ImuError, ImuLink, ImuUdpClient
from pimd.drivers.gr1.imu_serial import HipnucSerialImu
from pimd.drivers.gr1.motor_space import MotorSpace
from pimd.drivers.gr1.polling import wait_readable

STOP_PERIOD_S = 0.02
# Measured motor angles this far from the workspace are reported (closer is encoder and float32
# rounding at the edge of the joint-limit box).
UNREACHABLE_TOL = 1e-4
SIDES = ("left", "right")


class Transport(Protocol):
    joints: tuple[str, ...]

    def open(self) -> None: ...

    def close(self) -> None: ...

    def request_state(self) -> None: ...

    def wait(self, deadline: float) -> bool: ...

    def finish(self) -> MotorReadings: ...

    def send(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray, tau: np.ndarray) -> None: ...

    def stats(self) -> dict: ...


class GR1Driver(Driver):
    def __init__(self, joint_names: tuple[str, ...], transport: Transport, imu: ImuLink, geometry: AnkleGeometry,
                 faults: FaultLog, *, source: str, reply_timeout_s: float, loss_limit: int, stop_damping_s: float,
                 damping_kd: float, beyond_limits_rad: float, imu_timeout_s: float = 0.2, imu_tries: int = 3):
        self.joint_names = tuple(joint_names)
        self.transport = transport
        self.imu = imu
        self.faults = faults
        self.space = MotorSpace(self.joint_names, geometry)
        self.n = n = len(self.joint_names)
        self.reply_timeout_s = reply_timeout_s
        self.loss_limit = loss_limit
        self.stop_damping_s = stop_damping_s
        self.beyond_limits_rad = beyond_limits_rad
        self._sources = [f"{source}:{j}" for j in self.joint_names]
        self._ankle_names = [f"{source}:{side}_ankle" for side in SIDES]
        self._damping = JointCommand.damping(n, damping_kd)
        self._rows = CommandRows(n)
        self._imu_timeout_s, self._imu_tries = imu_timeout_s, imu_tries
        self._streak = np.zeros(n, dtype=int)
        self._imu_streak = 0
        self._imu_state: ImuState | None = None
        self._started = False
        self.ticks = 0
        self.counts = dict.fromkeys(("reads", "empty_reads", "writes", "bad_commands", "ankle_clamped",
                                     "ankle_unreachable", "timeout_streaks"), 0)
        self.max_streak = 0

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> None:
        if self._started:
            return
        self.imu.open()
        try:
            self.transport.open()
            self._first_imu()
        except BaseException:  # a failure or a Ctrl-C part way: actuators already enabled are disabled again
            self.transport.close()
            self.imu.close()
            raise
        self._started = True

    def _first_imu(self) -> None:
        for _ in range(self._imu_tries):
            self.imu.request()
            deadline = time.monotonic() + self._imu_timeout_s
            while self.imu.waiting:
                imu = self.imu.take()
                if imu is not None:
                    self._imu_state = imu
                    return
                if not wait_readable([self.imu.fileno()], deadline) and time.monotonic() >= deadline:
                    break
        raise GR1ImuError(f"GR-1 IMU: {self.imu.silence()} after {self._imu_tries} tries of "
                          f"{self._imu_timeout_s * 1e3:.0f} ms")

    def stop(self) -> None:
        """Damping for ``stop_damping_s`` (the state read each time: v1 FSA damps from the
        measured velocity), then disable the actuators / leave motor mode."""
        if not self._started:
            return
        end = time.monotonic() + self.stop_damping_s
        while True:
            self.read()
            self.write(self._damping)
            pause = min(STOP_PERIOD_S, end - time.monotonic())
            if pause <= 0:
                break
            time.sleep(pause)
        self.transport.close()
        self.imu.close()
        self._started = False

    # -- state in ------------------------------------------------------------------------------
    def read(self) -> RobotState | None:
        self.counts["reads"] += 1
        self.transport.request_state()
        self.imu.request()
        deadline = time.monotonic() + self.reply_timeout_s
        self.transport.wait(deadline)
        imu = self.imu.take()
        while imu is None and self.imu.waiting:
            if not wait_readable([self.imu.fileno()], deadline) and time.monotonic() >= deadline:
                break
            imu = self.imu.take()
        readings = self.transport.finish()
        self.imu.finish()
        stamp = time.monotonic()
        self._count_losses(readings.fresh, imu is not None)
        if imu is not None:
            self._imu_state = imu
        if not readings.fresh.any() or self._imu_state is None:
            self.counts["empty_reads"] += 1
            return None
        self.ticks += 1
        mapped = self.space.state_from_motors(readings.q, readings.dq, readings.tau)
        for side in np.flatnonzero(mapped.excess > UNREACHABLE_TOL):
            self.counts["ankle_unreachable"] += 1
            up, low = readings.q[self.space.slots[side]]
            # the workspace is the joint-limit box and the reported pose is clamped into it, so the loop's joint_limit
            # monitor cannot see an ankle past its limits: past the same margin, the driver reports it as uncontrolled
            far = mapped.excess[side] > self.beyond_limits_rad
            self.faults.note(self._ankle_names[side], "beyond_limits" if far else "ankle_unreachable",
                             f"GR-1 {SIDES[side]} ankle: motor angles ({up:.4f}, {low:.4f}) rad are "
                             f"{mapped.excess[side]:.2g} rad outside the mechanism's workspace (the joint-limit box): "
                             + ("past the joint-limit margin" if far else "nearest pose reported"),
                             float(mapped.excess[side]))
        return RobotState(stamp=stamp, q=mapped.q, dq=mapped.dq, tau=mapped.tau, imu=self._imu_state, seq=self.ticks)

    def _count_losses(self, fresh: np.ndarray, imu_fresh: bool) -> None:
        s = self._streak
        s[fresh] = 0
        s[~fresh] += 1
        self._imu_streak = 0 if imu_fresh else self._imu_streak + 1
        worst = max(int(s.max(initial=0)), self._imu_streak)
        self.max_streak = max(self.max_streak, worst)
        if worst < self.loss_limit:
            return
        for i in np.flatnonzero(s >= self.loss_limit):
            self._streak_fault(self._sources[i], int(s[i]))
        if self._imu_streak >= self.loss_limit:
            self._streak_fault(IMU_SOURCE, self._imu_streak)

    def _streak_fault(self, source: str, streak: int) -> None:
        self.counts["timeout_streaks"] += 1
        self.faults.note(source, "timeout_streak", f"{source}: {streak} ticks in a row without a valid reply "
                         f"(limit {self.loss_limit})", float(streak))

    # -- command out ---------------------------------------------------------------------------
    def write(self, cmd: JointCommand) -> None:
        rows = self._rows(cmd)
        if rows is None:
            self.counts["bad_commands"] += 1
            self.faults.note("gr1:command", "bad_command", f"GR-1: q, dq, kp, kd, tau_ff must be finite numbers "
                             f"within ±{COMMAND_VALUE_MAX:g} of shape ({self.n},), got shapes "
                             f"{self._rows.shapes(cmd)}: sent damping")
            rows = self._rows(self._damping)
        m = self.space.command_to_motors(*rows)
        for side in np.flatnonzero(m.clamped):
            self.counts["ankle_clamped"] += 1
            pitch, roll = rows[0][self.space.slots[side]]
            self.faults.note(self._ankle_names[side], "ankle_clamped", f"GR-1 {SIDES[side]} ankle: target pitch {pitch:.4f}, "
                             f"roll {roll:.4f} rad is outside the workspace: clamped to it")
        self.transport.send(m.q, m.dq, m.kp, m.kd, m.tau)
        self.counts["writes"] += 1

    # -- faults and counters -------------------------------------------------------------------
    def poll_faults(self) -> list[Fault]:
        return self.faults.drain()

    def stats(self) -> dict:
        return {**self.transport.stats(), **self.counts, "max_streak": self.max_streak, "imu": dict(self.imu.counts),
                "fault_totals": dict(self.faults.totals)}


def make_imu(cfg: ImuLinkConfig, faults: FaultLog) -> ImuLink:
    if cfg.kind == "hipnuc":
        return HipnucSerialImu(cfg.device, cfg.baudrate, faults)
    return ImuUdpClient(cfg.ip, cfg.port, faults)


def _geometry(robot) -> AnkleGeometry:
    return AnkleGeometry.for_variant(robot.variant or "T1")


def make_fsa_driver(robot, endpoints: dict | None = None) -> GR1Driver:
    """``transports.fsa-udp`` of the robot config, the endpoints file's keys merged on top."""
    cfg = load_fsa_config(robot, endpoints)
    faults = FaultLog()
    imu = make_imu(cfg.imu, faults)
    transport = FsaTransport(robot.joint_names, cfg, faults)
    return GR1Driver(robot.joint_names, transport, imu, _geometry(robot), faults, source="fsa",
                     reply_timeout_s=cfg.reply_timeout_s, loss_limit=cfg.loss_limit, stop_damping_s=cfg.stop_damping_s,
                     damping_kd=robot.stand.damping_kd, beyond_limits_rad=robot.safety.joint_limit_margin,
                     imu_timeout_s=cfg.discovery_timeout_s,
                     imu_tries=cfg.discovery_tries)


def make_can_driver(robot, endpoints: dict | None = None, bus_factory: BusFactory | None = None) -> GR1Driver:
    """``transports.can`` of the robot config, the endpoints file's keys merged on top."""
    cfg = load_can_config(robot, endpoints)
    faults = FaultLog()
    imu = make_imu(cfg.imu, faults)
    transport = CanTransport(robot.joint_names, cfg, faults, **({"bus_factory": bus_factory} if bus_factory else {}))
    return GR1Driver(robot.joint_names, transport, imu, _geometry(robot), faults, source="can",
                     reply_timeout_s=cfg.reply_timeout_s, loss_limit=cfg.loss_limit, stop_damping_s=cfg.stop_damping_s,
                     damping_kd=robot.stand.damping_kd, beyond_limits_rad=robot.safety.joint_limit_margin,
                     imu_timeout_s=cfg.discovery_timeout_s,
                     imu_tries=cfg.discovery_tries)


"""The in-process emulated driver: the daemon's Driver interface over an Emulator, stepped in
lockstep by the loop's clock. State comes in hardware joint order, as from the real robot."""
from __future__ import annotations

import time

from pimd.drivers.base import Driver, JointCommand, RobotState
from pimd.drivers.emulator import Emulator


class EmulatedDriver(Driver):
    def __init__(self, emulator: Emulator):
        self.emulator = emulator
        self.joint_names = emulator.robot.joint_names
        self._last_tick = -1

    def start(self) -> None:
        self._last_tick = -1

    def stop(self) -> None:
        self.emulator.apply(JointCommand.damping(len(self.joint_names), self.emulator.robot.stand.damping_kd))

    def read(self) -> RobotState | None:
        if self.emulator.ticks == self._last_tick:
            return None
        self._last_tick = self.emulator.ticks
        return self.emulator.state(time.monotonic())

    def write(self, cmd: JointCommand) -> None:
        self.emulator.apply(cmd)

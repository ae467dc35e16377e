"""The in-process emulated driver: the daemon's Driver interface over an Emulator, stepped in
lockstep by the loop's clock. State comes in hardware joint order, as from the real robot.

Like a real robot's state packet, the sample is taken when the physics period ends (the
emulator calls back after each step_tick), so read() only hands over what arrived. Like the
robots' drivers, the emulated robot damps on a command that is not finite numbers within
COMMAND_VALUE_MAX of the right shape, and the driver reports a 'bad_command' fault."""
from __future__ import annotations

import time

from pimd.drivers.base import Driver, Fault, JointCommand, RobotState
from pimd.drivers.emulator import Emulator

CMD_SOURCE = "emulated:command"


class EmulatedDriver(Driver):
    def __init__(self, emulator: Emulator):
        self.emulator = emulator
        self.joint_names = emulator.robot.joint_names
        self._last_tick = -1
        self._arrived: RobotState | None = None
        self._damping = JointCommand.damping(len(self.joint_names), emulator.robot.stand.damping_kd)
        emulator.on_tick = self._sample

    def _sample(self) -> None:
        self._arrived = self.emulator.state(time.monotonic())

    def start(self) -> None:
        self._last_tick = -1

    def stop(self) -> None:
        self.emulator.apply(self._damping)

    def read(self) -> RobotState | None:
        emu = self.emulator
        if emu.ticks == self._last_tick:
            return None
        self._last_tick = emu.ticks
        s, self._arrived = self._arrived, None
        if s is None or s.seq != emu.ticks:  # no sample of this period yet (the first read, after a reset)
            s = emu.state(time.monotonic())
        return s

    def write(self, cmd: JointCommand) -> None:
        self.emulator.apply(cmd)  # checked when the physics takes it (Emulator.step), as a motor bus would

    def poll_faults(self) -> list[Fault]:
        emu = self.emulator
        out = [Fault(CMD_SOURCE, "bad_command", message=f"emulated robot: {why}") for why in emu.command_rejections]
        emu.command_rejections.clear()
        return out

    def stats(self) -> dict:
        return {"bad_commands": self.emulator.bad_commands}

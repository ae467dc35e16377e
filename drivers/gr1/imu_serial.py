"""GR-1's HiPNUC IMU on its USB serial port (pyserial): the driver's end of the 500 Hz stream.

The unit sends 0x91 frames on its own (:mod:`hipnuc`); nothing is asked. Each tick
``request`` reads what has arrived and arms the tick, ``take`` hands on the newest sample that
arrived since the last one handed on (remapped to the base frame: :func:`imu.remap_upside_down`),
``finish`` at the deadline notes a tick without one as ``timeout`` (the driver turns
``loss_limit`` of those in a row into ``timeout_streak``, which damps). A sample's age is the
time since the host read its bytes (the port is read at each tick's start and while it waits);
the largest age a tick used is ``max_age_ms``.

Nothing here raises after ``open``: read errors (a unit unplugged) are counted and noted under
``gr1:imu``; the missing samples then make the streak.
"""
from __future__ import annotations

import errno
import os
import time

import serial

from pimd.drivers.base import ImuState
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.hipnuc import HipnucDecoder, HipnucSample
from pimd.drivers.gr1.imu import IMU_SOURCE, GR1ImuError, remap_upside_down

READ_MAX = 4096  # bytes per read call (a tty hands over at most about this much per read)
READS_MAX = 16  # read calls per drain at most: a flood of bytes must not hold the tick
_HINTS = {errno.ENOENT: " (unit unplugged, or another device name: imu.device)",
          errno.EACCES: " (the user pimd runs as needs the port's group, usually dialout)"}


def to_base(sample: HipnucSample) -> ImuState:
    """The unit's reading in the base frame; HiPNUC sends (w, x, y, z), the remap reads (x, y, z, w)."""
    w, x, y, z = sample.quat_wxyz
    return remap_upside_down((x, y, z, w), sample.gyro_dps, sample.acc_g)


class HipnucSerialImu:
    def __init__(self, device: str, baudrate: int, faults: FaultLog, open_port=serial.Serial):
        self.device, self.baudrate = device, baudrate
        self.faults = faults
        self._open_port = open_port
        self.port: serial.Serial | None = None
        self.decoder = HipnucDecoder()
        self._newest: HipnucSample | None = None
        self._newest_at = 0.0  # time.monotonic() when its bytes were read
        self._new = False  # a sample arrived that was not handed on yet
        self._pending = False
        self._own = dict.fromkeys(("bytes", "timeouts", "read_errors"), 0)
        self._max_age_s = 0.0

    @property
    def name(self) -> str:
        return self.device

    @property
    def counts(self) -> dict:
        return {**self.decoder.counts, **self._own, "max_age_ms": round(self._max_age_s * 1e3, 2)}

    def open(self) -> None:
        try:  # pyserial opens non-blocking, sets raw mode and the rate, and drops what waited in the port
            self.port = self._open_port(self.device, self.baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as e:
            code = getattr(e, "errno", None)
            detail = os.strerror(code) + _HINTS.get(code, "") if isinstance(code, int) else str(e)
            raise GR1ImuError(f"GR-1 IMU: cannot open the HiPNUC serial port {self.device} at {self.baudrate} baud: "
                              f"{detail}") from None

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None

    def fileno(self) -> int:
        return self.port.fileno()

    def silence(self) -> str:
        """What arrived instead of a sample, for the start-up error."""
        c = self.decoder.counts
        got = (f"{self._own['bytes']} bytes read: {c['frames']} good 0x91 frames, {c['bad_crc']} bad CRC, "
               f"{c['bytes_skipped']} bytes skipped, {c['other_tags']} other packets, {c['bad_values']} not a reading")
        hint = "; garbage at a wrong baud rate reads like this" if self._own["bytes"] and not c["frames"] else ""
        return f"no HiPNUC 0x91 frame from {self.device} at {self.baudrate} baud ({got}{hint})"

    def request(self) -> None:
        self._read()
        self._pending = True

    @property
    def waiting(self) -> bool:
        return self._pending

    def take(self) -> ImuState | None:
        """The newest sample not handed on yet, in the base frame (non-blocking)."""
        if self._pending and not self._new:
            self._read()
        if not (self._pending and self._new):
            return None
        self._pending = self._new = False
        self._note_age()
        return to_base(self._newest)

    def finish(self) -> None:
        if not self._pending:
            return
        self._pending = False
        self._own["timeouts"] += 1
        if self._newest is None:
            self.faults.note(IMU_SOURCE, "timeout", f"IMU: {self.silence()} yet")
            return
        age = self._note_age()
        self.faults.note(IMU_SOURCE, "timeout", f"IMU: no new HiPNUC frame from {self.device} this tick: the newest "
                         f"is {age * 1e3:.0f} ms old")

    def _note_age(self) -> float:
        age = time.monotonic() - self._newest_at
        self._max_age_s = max(self._max_age_s, age)
        return age

    def _read(self) -> None:
        """Everything waiting, so that the newest sample is the newest frame (a stalled tick leaves more
        than one read's worth behind)."""
        samples = []
        for _ in range(READS_MAX):
            try:
                data = self.port.read(READ_MAX)
            except (serial.SerialException, OSError) as e:  # unplugged, or the emulator's pty closed
                self._own["read_errors"] += 1
                self.faults.note(IMU_SOURCE, "receive_error", f"IMU: reading {self.device} failed: {e}")
                break
            if not data:
                break
            self._own["bytes"] += len(data)
            samples += self.decoder.feed(data)
        if samples:
            self._newest, self._newest_at, self._new = samples[-1], time.monotonic(), True

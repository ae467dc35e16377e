"""The emulated GR-1's HiPNUC IMU for ``pimd-emulate --imu hipnuc``: 0x91 frames at the unit's
500 Hz on a pseudo-terminal, what the unit would report for the emulated base (mounted upside
down: :func:`imu.reading_upside_down`), its own clock in ms advancing with each frame."""
from __future__ import annotations

import threading
import time

from pimd.drivers.base import ImuState
from pimd.drivers.gr1.hipnuc import encode_imu91
from pimd.drivers.gr1.imu import reading_upside_down
from pimd.drivers.gr1.pty_port import PtyPort

RATE_HZ = 500
BEHIND_S = 0.1  # this far behind (a busy machine), the writer drops its debt instead of bursting


class HipnucPty:
    def __init__(self, rate_hz: float = RATE_HZ):
        self.port = PtyPort("imu")
        self.period_s = 1.0 / rate_hz
        self._reading: tuple | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0

    def endpoint(self) -> dict:
        return {"kind": "hipnuc", "device": self.port.path}

    def set(self, imu: ImuState) -> None:
        reading = reading_upside_down(imu)
        with self._lock:
            self._reading = reading

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="gr1-hipnuc-face", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                reading = self._reading
            if reading is not None:  # the unit sends nothing before its first sample
                quat, gyro, acc = reading
                self.port.write(encode_imu91(round(self.frames * self.period_s * 1e3), acc, gyro, quat))
                self.frames += 1
            next_at += self.period_s
            pause = next_at - time.monotonic()
            if pause < -BEHIND_S:
                next_at = time.monotonic()
            self._stop.wait(max(0.0, pause))

    def stats(self) -> dict:
        return {"imu_frames": self.frames, "imu_bytes_dropped": self.port.dropped}

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._thread = None
        self.port.close()

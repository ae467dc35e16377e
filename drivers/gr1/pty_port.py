"""A serial device on a pseudo-terminal, for pimd-emulate's GR-1 faces (slcan adapters, the
HiPNUC IMU): the driver opens the slave end as it would a USB serial port."""
from __future__ import annotations

import os
import tty


class PtyPort:
    """One pseudo-terminal: the master end is the device (an adapter, the IMU), the slave end
    the serial port the driver opens."""

    def __init__(self, name: str):
        self.name = name
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no CR translation, before anyone opens it
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.buffer = b""
        self.dropped = 0  # bytes the host did not take (its side full or closed)

    def write(self, data: bytes) -> None:
        try:
            self.dropped += len(data) - os.write(self.master, data)  # a full buffer takes part of it
        except (BlockingIOError, OSError):
            self.dropped += len(data)

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)

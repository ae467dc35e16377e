"""sd_notify(3) without libsystemd: datagrams to $NOTIFY_SOCKET (a path, or an abstract
socket name starting with '@'). Outside systemd (no NOTIFY_SOCKET) every call is a no-op.
Sends never block and never raise: the control loop calls them."""
from __future__ import annotations

import logging
import os
import socket
import time
from typing import Callable, Mapping

log = logging.getLogger("pimd.sdnotify")


class Notifier:
    def __init__(self, env: Mapping[str, str] | None = None):
        env = os.environ if env is None else env
        addr = env.get("NOTIFY_SOCKET", "")
        if addr.startswith("@"):
            addr = "\0" + addr[1:]  # Linux abstract namespace
        self.address = addr or None
        self.failures = 0
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        # the watchdog period systemd expects, only if it is meant for this process
        usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        ours = not pid or (pid.isdigit() and int(pid) == os.getpid())
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 and ours else None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, **fields: str | int) -> bool:
        """Send KEY=value lines (keys upper-cased); False if not under systemd or the send failed."""
        if self._sock is None:
            return False
        msg = "\n".join(f"{k.upper()}={v}" for k, v in fields.items()).encode()
        try:
            self._sock.sendto(msg, self.address)
            return True
        except OSError as e:  # socket gone or full: systemd will notice the missing pings itself
            self.failures += 1
            if self.failures == 1:
                log.warning("sd_notify to %r failed: %s", self.address, e)
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify(ready=1, **({"status": status} if status else {}))

    def watchdog(self) -> bool:
        return self.notify(watchdog=1)

    def status(self, text: str) -> bool:
        return self.notify(status=text.replace("\n", " "))

    def stopping(self) -> bool:
        return self.notify(stopping=1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class Watchdog:
    """Pings systemd's watchdog at half its period, and only on ticks that met their deadline:
    a loop that keeps overrunning stops pinging and systemd restarts the service."""

    def __init__(self, notifier: Notifier, period_s: float | None = None, clock: Callable[[], float] = time.monotonic):
        self.notifier = notifier
        period = period_s if period_s is not None else notifier.watchdog_s
        self.interval = None if period is None else period / 2.0
        self.clock = clock
        self.pings = 0
        self.withheld = 0  # late ticks on which a ping was due
        self._last: float | None = None

    def tick(self, on_time: bool) -> None:
        if self.interval is None:
            return
        now = self.clock()
        if self._last is not None and now - self._last < self.interval:
            return
        if not on_time:
            self.withheld += 1
            return
        if self.notifier.watchdog():
            self.pings += 1
        self._last = now

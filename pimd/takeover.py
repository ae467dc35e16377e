"""Whether the last run may have left the robot up, so that a restart does not drop it limp.

A run that stood the robot up marks it in the daemon's state directory ($STATE_DIRECTORY, which
systemd's `StateDirectory=` sets): `<robot>.robot-up`, from the first mode other than passive
until the robot is back in passive (an operator's reset). A start that finds the mark begins in
damp instead of passive (zero torque): after a watchdog restart, a crash or a SIGKILL the robot
may still stand on the last command it got, and leaving damp needs an explicit operator request
(`pimd-ctl reset`, then `mode stand`). Without $STATE_DIRECTORY (a run by hand, tests) nothing
is marked and every start is passive."""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Mapping

from pimd.modes import Mode

log = logging.getLogger("pimd.takeover")
MARK_SUFFIX = ".robot-up"


class TakeoverGuard:
    def __init__(self, robot: str, env: Mapping[str, str] | None = None):
        state_dir = (os.environ if env is None else env).get("STATE_DIRECTORY", "").split(":")[0]
        self.path = Path(state_dir) / f"{robot}{MARK_SUFFIX}" if state_dir else None
        self.previous: str | None = None  # what the mark said at the start: the last run left the robot up
        if self.path is not None:
            try:
                self.previous = self.path.read_text().strip() or "no details"
            except FileNotFoundError:
                pass
            except OSError as e:  # unreadable: assume the worst
                self.previous = f"mark unreadable: {e.strerror or e}"
        self._up = self.previous is not None
        self._failed = False

    def apply(self, loop) -> None:
        """Before the run: damp from the first state on if the last run left the robot up."""
        if self.previous is None:
            return
        why = f"the last run left the robot up ({self.previous})"
        log.warning("%s: starting in damp, not passive; pimd-ctl reset leaves it", why)
        loop.modes.enter(Mode.DAMP, loop.clock.now(), why)

    def track(self, mode: Mode) -> None:
        """After each tick: mark on leaving passive, unmark on coming back. Never raises."""
        up = mode != Mode.PASSIVE
        if self.path is None or up == self._up:
            return
        self._up = up
        try:
            if up:
                self.path.write_text(f"{mode.value} since {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}\n")
            else:
                self.path.unlink(missing_ok=True)
        except OSError as e:  # a restart would then start in passive: say so once
            if not self._failed:
                self._failed = True
                log.error("%s: not %s: %s (a restart may start in passive)", self.path, "written" if up else "removed",
                          e.strerror or e)

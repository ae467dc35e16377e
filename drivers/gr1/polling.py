"""Waiting for replies until a tick's deadline, without blocking past it."""
from __future__ import annotations

import select
import time


def wait_readable(fds: list[int], deadline: float) -> bool:
    """Block until one of ``fds`` is readable or ``deadline`` (time.monotonic) passes; True
    when something may be readable."""
    timeout = deadline - time.monotonic()
    if timeout <= 0:
        return False
    try:
        ready, _, _ = select.select(fds, [], [], timeout)
    except InterruptedError:
        return True
    return bool(ready)

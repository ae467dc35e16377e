"""Tick clocks: real time (absolute deadlines, overruns counted) or lockstep with an emulator."""
from __future__ import annotations

import asyncio
import time
from typing import Callable

SPIN_S = 0.002  # asyncio wakes ~1 ms late at p99 (epoll ms timeouts): sleep to 2 ms before, spin the rest


class RealtimeClock:
    def __init__(self, period: float, advance: Callable[[], None] | None = None):
        self.period = period
        self.advance = advance  # in-process emulator: physics for this period, then wait
        self.overruns = 0
        self.late_streak = 0  # consecutive ticks that missed their deadline, skipped slots included
        # set by the first wait: the schedule starts with the first tick, not when the clock was built (the
        # driver's start in between, a GR-1 enabling actuators and waiting for its IMU, would count as a stall)
        self._deadline: float | None = None

    def now(self) -> float:
        return time.monotonic()

    async def wait(self) -> None:
        if self.advance is not None:
            self.advance()
        now = time.monotonic()
        if self._deadline is None:
            self._deadline = now + self.period
        if now > self._deadline:
            self.overruns += 1
            missed = int((now - self._deadline) / self.period)
            # a stall of several periods is as many ticks without a command: the streak counts them
            self.late_streak += 1 + missed
            self._deadline += (missed + 1) * self.period  # skip missed slots; never burst to catch up
            await asyncio.sleep(0)
            return
        self.late_streak = 0
        if self._deadline - now > SPIN_S:
            await asyncio.sleep(self._deadline - now - SPIN_S)
        while time.monotonic() < self._deadline:
            pass
        self._deadline += self.period


class LockstepClock:
    """Time advances exactly one period per tick, driven by the emulator: deterministic and
    faster than real time."""

    def __init__(self, period: float, advance: Callable[[], None]):
        self.period = period
        self.advance = advance
        self.overruns = 0
        self.late_streak = 0  # robot time cannot be late
        self._t = 0.0

    def now(self) -> float:
        return self._t

    async def wait(self) -> None:
        self.advance()
        self._t += self.period
        await asyncio.sleep(0)  # let other tasks (operator input, status) run

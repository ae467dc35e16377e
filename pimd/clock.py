"""Tick clocks: real time (absolute deadlines, overruns counted) or lockstep with an emulator."""
from __future__ import annotations

import asyncio
import gc
import time
from typing import Awaitable, Callable

SPIN_S = 0.002  # asyncio wakes ~1 ms late at p99 (epoll ms timeouts): sleep to 2 ms before, spin the rest


def settle_memory() -> None:
    """Collect the start-up's garbage and freeze what is left (imports, model, policy): Python's full
    collections then pass those objects over. One full collection over them took 75-87 ms on this
    project's 2-core machine when idle, up to 570 ms under load: at any tick of a run, a stall of many
    periods. For a real-time run, before the driver starts (nothing is commanded yet, no deadline waits)."""
    gc.collect()
    gc.freeze()


class RealtimeClock:
    """Tick k's deadline is the first tick's wake-up + k periods (computed, not summed: no drift).
    `time_source` and `sleep` are the wall clock and asyncio's by default; tests give their own."""

    def __init__(self, period: float, advance: Callable[[], None] | None = None, *,
                 time_source: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep):
        self.period = period
        self.advance = advance  # in-process emulator: physics for this period, then wait
        self._time, self._sleep = time_source, sleep
        self.overruns = 0  # wake-ups past their deadline
        self.late_streak = 0  # consecutive ticks that missed their deadline, skipped slots included
        self.late_max_s = 0.0  # the latest wake-up, s past its deadline
        # set by the first wait: the schedule starts with the first tick, not when the clock was built (the
        # driver's start in between, a GR-1 enabling actuators and waiting for its IMU, would count as a stall)
        self._start: float | None = None
        self._slot = 0  # the deadline is _start + _slot * period

    def now(self) -> float:
        return self._time()

    @property
    def _deadline(self) -> float | None:
        return None if self._start is None else self._start + self._slot * self.period

    async def wait(self) -> None:
        if self.advance is not None:
            self.advance()
        now = self._time()
        if self._start is None:
            self._start, self._slot = now, 1
        deadline = self._deadline
        if now > deadline:
            late = now - deadline
            self.overruns += 1
            self.late_max_s = max(self.late_max_s, late)
            missed = int(late / self.period)
            # a stall of several periods is as many ticks without a command: the streak counts them
            self.late_streak += 1 + missed
            self._slot += missed + 1  # skip missed slots; never burst to catch up
            await self._sleep(0)
            return
        self.late_streak = 0
        if deadline - now > SPIN_S:
            await self._sleep(deadline - now - SPIN_S)
        while self._time() < deadline:
            pass
        self._slot += 1


class LockstepClock:
    """Time advances exactly one period per tick, driven by the emulator: deterministic and
    faster than real time."""

    def __init__(self, period: float, advance: Callable[[], None]):
        self.period = period
        self.advance = advance
        self.overruns = 0
        self.late_streak = 0  # robot time cannot be late
        self.late_max_s = 0.0
        self._t = 0.0

    def now(self) -> float:
        return self._t

    async def wait(self) -> None:
        self.advance()
        self._t += self.period
        await asyncio.sleep(0)  # let other tasks (operator input, status) run

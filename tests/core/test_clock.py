"""The real-time clock on a time source of the test's own (deterministic: time moves only when the
clock sleeps or spins, or when the test stalls it): no drift, overrun accounting, a late start."""
import asyncio

import pytest

from pimd.clock import SPIN_S, RealtimeClock

PERIOD = 0.02
READ_S = 1e-5  # each reading of the fake clock takes this long: what the spin-wait costs


class FakeTime:
    def __init__(self, t0: float = 1000.0):
        self.t = t0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        self.t += READ_S
        return self.t

    async def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s


def make_clock() -> tuple[RealtimeClock, FakeTime]:
    fake = FakeTime()
    return RealtimeClock(PERIOD, time_source=fake, sleep=fake.sleep), fake


def run_ticks(clock: RealtimeClock, fake: FakeTime, n: int, stall=lambda k: 0.0) -> list[float]:
    """n waits, the work before wait k taking stall(k) seconds; each wake-up's time."""
    wakes = []

    async def go() -> None:
        for k in range(n):
            fake.t += stall(k)
            await clock.wait()
            wakes.append(fake.t)

    asyncio.run(go())
    return wakes


def test_no_drift_over_many_ticks():
    """Each wake-up is at the first one + k periods (to a few readings of the clock), tick 20000 too:
    a clock that scheduled from its wake-up would have drifted by the spin's overshoot every tick."""
    clock, fake = make_clock()
    n = 20000
    wakes = run_ticks(clock, fake, n)
    start = wakes[0] - PERIOD
    errors = [w - (start + (k + 1) * PERIOD) for k, w in enumerate(wakes)]
    assert -1e-9 <= min(errors) and max(errors) < 3 * READ_S, (min(errors), max(errors))
    assert clock.overruns == 0 and clock.late_streak == 0 and clock.late_max_s == 0.0
    # it sleeps to SPIN_S before each deadline and spins the rest
    assert all(s == pytest.approx(PERIOD - SPIN_S, abs=3 * READ_S) for s in fake.sleeps[1:])


def test_a_stall_counts_its_missed_slots_and_the_schedule_stays_on_its_grid():
    """A stall of 3.5 periods before tick 10: one overrun, a streak of 3 (the late tick and the two
    slots it missed: the robot went that long without a command, so overrun_streak sees a long stall
    at once), the lateness recorded; the clock skips the missed slots instead of bursting to catch
    up, the next tick is on time and on the first tick's grid, and ends the streak."""
    clock, fake = make_clock()
    streaks = []
    wakes = []

    async def go() -> None:
        for k in range(20):
            if k == 10:
                fake.t += 3.5 * PERIOD
            await clock.wait()
            wakes.append(fake.t)
            streaks.append(clock.late_streak)

    asyncio.run(go())
    start = wakes[0] - PERIOD
    assert clock.overruns == 1
    assert streaks[10] == 3 and streaks[9] == 0 and streaks[11:] == [0] * 9
    assert clock.late_max_s == pytest.approx(2.5 * PERIOD, abs=5 * READ_S)
    assert wakes[10] - wakes[9] == pytest.approx(3.5 * PERIOD, abs=5 * READ_S)  # returned at once, no sleep
    slots = [(w - start) / PERIOD for w in wakes]
    assert slots[11] == pytest.approx(14, abs=1e-3)  # slots 11-13 skipped: the next deadline is slot 14
    assert [round(s) for s in slots[11:]] == list(range(14, 23))  # one period apart again, no burst


def test_overruns_count_each_late_wakeup_and_a_stall_of_exactly_one_period():
    clock, fake = make_clock()
    stalls = {3: 1.2 * PERIOD, 4: 1.2 * PERIOD, 7: 0.5 * PERIOD, 12: 2.0 * PERIOD}
    streak = []

    async def go() -> None:
        for k in range(16):
            fake.t += stalls.get(k, 0.0)
            await clock.wait()
            streak.append(clock.late_streak)

    asyncio.run(go())
    # 1.2: late by 0.2 (streak 1), then again (2); 0.5 of a period is work that fits: on time;
    # 2.0: late by 1.0 and a bit, one slot missed (1 + 1)
    assert clock.overruns == 3
    assert streak[3:6] == [1, 2, 0] and streak[7] == 0 and streak[12] == 2 and streak[13] == 0


def test_a_late_start_is_not_an_overrun():
    """The clock is built, then the driver takes 5 s to start (a GR-1 enabling its actuators):
    the schedule begins at the first wait, so nothing is late."""
    clock, fake = make_clock()
    fake.t += 5.0
    wakes = run_ticks(clock, fake, 5)
    assert clock.overruns == 0 and clock.late_streak == 0
    assert [round((w - wakes[0]) / PERIOD, 3) for w in wakes] == [0, 1, 2, 3, 4]


def test_a_tenth_of_a_second_stall_is_a_streak_of_five():
    """The README's figure for overrun_streak: a 0.1 s stall at 50 Hz is 5, the default threshold."""
    clock, fake = make_clock()
    run_ticks(clock, fake, 3)
    run_ticks(clock, fake, 1, stall=lambda k: 0.1)
    assert clock.late_streak == 5

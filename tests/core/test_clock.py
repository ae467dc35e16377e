"""The real-time clock's overrun accounting: a stall of several periods is that many late ticks."""
import asyncio
import time

from pimd.clock import RealtimeClock


def test_a_stall_counts_its_missed_slots_in_the_late_streak():
    """The loop stalled for over 5 periods (a paused process, a blocked call): the robot went that many
    ticks without a command, so one late wake-up must count as all of them, or overrun_streak (5 ticks
    by default) would never see it. The clock still skips the slots instead of bursting to catch up."""
    clock = RealtimeClock(0.01)

    async def stall() -> None:
        await clock.wait()
        time.sleep(0.065)
        await clock.wait()

    asyncio.run(stall())
    assert clock.late_streak >= 6
    assert clock._deadline > time.monotonic()  # the next tick is in the future: no burst of late ticks

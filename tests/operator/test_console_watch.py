"""Which consoles the daemon watches, and what needs one: each console's heartbeats on their own
(a dead console is not hidden by a live one, nor by another closing cleanly), and no walk and no
motion while no console watches (a one-shot `pimd-ctl mode walk`, a script on cmd/vel alone)."""
import asyncio
import json

import numpy as np
import pytest

from pimd.modes import Mode
from pimd.operator_bus import OperatorBus, OperatorLink
from pimd.safety import Reaction


@pytest.fixture
def wired(loop, bus_config):
    clock = [0.0]
    bus = OperatorBus(bus_config, "h1", clock=lambda: clock[0])
    return loop, bus, OperatorLink(bus), clock


def _ticks(loop, n, on_tick=None):
    asyncio.run(loop.run(n, on_tick))


def _beat(bus, console, seq, end=False):
    bus.receive("heartbeat", json.dumps({"seq": seq, "console": console} | ({"end": True} if end else {})).encode())


def _hold(loop):
    _ticks(loop, 1)
    assert loop.request("stand")
    _ticks(loop, int(loop.robot.stand.standup_s / loop.clock.period) + 2)
    assert loop.modes.mode == Mode.HOLD


def test_a_dead_console_is_not_masked_by_a_live_one(wired):
    loop, bus, link, clock = wired
    _beat(bus, "a", 1)  # console a: then killed (no closing heartbeat)
    for k in range(1, 10):  # console b keeps beating at 10 Hz
        clock[0] = 0.1 * k
        _beat(bus, "b", k)
        _ticks(loop, 1, link.service)
    trip = loop.safety.latched
    assert trip is not None and (trip.monitor, trip.reaction) == ("heartbeat_lost", Reaction.STOP)
    assert trip.value == pytest.approx(0.6)  # console a's silence, tripped on the first tick past 0.5 s


def test_a_clean_end_ends_only_that_consoles_watch(wired):
    loop, bus, link, clock = wired
    _beat(bus, "a", 1)
    _beat(bus, "b", 1)
    clock[0] = 0.2
    _beat(bus, "b", 2, end=True)  # b closes cleanly; a has died
    _ticks(loop, 1, link.service)
    assert loop.safety.latched is None
    clock[0] = 0.6
    _ticks(loop, 1, link.service)
    assert loop.safety.latched is not None and loop.safety.latched.monitor == "heartbeat_lost"


def test_a_one_shot_walk_with_no_console_is_refused(wired, caplog):
    loop, bus, link, clock = wired
    _hold(loop)
    bus.receive("mode", b'{"mode": "walk"}')  # pimd-ctl mode walk: no heartbeat at all
    _ticks(loop, 2, link.service)
    assert loop.modes.mode == Mode.HOLD
    assert "operator walk refused: no operator console is watching" in caplog.text
    assert bus.stats()["unwatched_walk"] == 1

    _beat(bus, "teleop", 1)  # with a console watching, the same request is taken
    bus.receive("mode", b'{"mode": "walk"}')
    _ticks(loop, 1, link.service)
    assert loop.modes.mode == Mode.WALK


def test_a_velocity_with_no_console_is_refused_a_stop_is_not(wired):
    loop, bus, link, clock = wired
    bus.receive("vel", b'{"vx": 0.4, "vy": 0.0, "wz": 0.0}')
    _ticks(loop, 1, link.service)
    assert not loop.command.any() and bus.stats()["unwatched_velocity"] == 1
    _beat(bus, "teleop", 1)
    clock[0] = 0.1
    bus.receive("vel", b'{"vx": 0.4, "vy": 0.0, "wz": 0.0}')
    _ticks(loop, 1, link.service)
    np.testing.assert_allclose(loop.command, [0.4, 0.0, 0.0])
    _beat(bus, "teleop", 2, end=True)
    bus.receive("vel", b'{"vx": 0.0, "vy": 0.0, "wz": 0.0}')  # teleop's last words: zero, then the end
    bus.receive("vel", b'{"vx": 0.3, "vy": 0.0, "wz": 0.0}')  # someone else, unwatched
    _ticks(loop, 1, link.service)
    assert not loop.command.any()


def test_consoles_beyond_the_limit_are_refused_and_reset_forgets_the_lost(wired):
    from pimd.operator_bus import MAX_CONSOLES
    loop, bus, link, clock = wired
    for i in range(MAX_CONSOLES + 1):
        _beat(bus, f"c{i}", 1)
    assert bus.consoles == MAX_CONSOLES and bus.stats()["consoles_full"] == 1
    clock[0] = 1.0
    _beat(bus, "c0", 2)  # one of them is alive, the others died
    assert bus.forget_lost_console(0.5) == pytest.approx(1.0)
    assert bus.consoles == 1 and bus.heartbeat_age() == 0.0

"""The daemon's side of the bus on the in-process MuJoCo H1 (lockstep), commands coming
over real zenoh from an operator session: velocity, modes, e-stop within 2 ticks,
heartbeat loss -> STOP, reset, state published."""
import asyncio
import json

import numpy as np
import pytest

from pimd.emulated_run import build_emulated_loop
from pimd.modes import Mode
from pimd.operator_bus import OperatorBus, OperatorLink
from pimd.robot_config import load_robot_config
from pimd.safety import Reaction
from pimd.terrain import make_terrain


def _ticks(loop, n, on_tick=None):
    asyncio.run(loop.run(n, on_tick))


def _until_received(bus, wait_for, n):
    assert wait_for(lambda: bus.stats().get("accepted", 0) >= n), bus.stats()


def test_commands_drive_the_loop_and_estop_damps_within_two_ticks(loop, bus, console, wait_for):
    link = OperatorLink(bus)
    op = console("operator")
    pubs = {t: op.declare_publisher(bus.keys.cmd(t)) for t in ("vel", "mode", "estop", "reset", "heartbeat")}
    assert wait_for(lambda: all(p.matching_status.matching for p in pubs.values()))

    pubs["heartbeat"].put('{"seq": 1, "console": "test"}')  # a velocity is taken only from a watched bus
    assert wait_for(lambda: bus.consoles == 1)
    pubs["mode"].put('{"mode": "stand"}')
    pubs["vel"].put('{"vx": 3.0, "vy": 0.1, "wz": -0.2}')
    _until_received(bus, wait_for, 2)
    _ticks(loop, 2, link.service)
    assert loop.modes.mode == Mode.STANDUP
    np.testing.assert_allclose(loop.command, [1.0, 0.1, -0.2], rtol=1e-6)  # vx clamped to the default limit
    pubs["heartbeat"].put('{"seq": 2, "console": "test", "end": true}')
    assert wait_for(lambda: bus.consoles == 0)

    _ticks(loop, 130, link.service)
    assert loop.modes.mode == Mode.HOLD
    pubs["estop"].put('{"reason": "test"}')
    _until_received(bus, wait_for, 3)
    start = loop.ticks
    modes = []
    _ticks(loop, 3, lambda lp: (link.service(lp), modes.append(lp.modes.mode)))
    assert loop.safety.latched.monitor == "estop:operator" and loop.safety.reaction == Reaction.DAMP
    assert Mode.DAMP in modes[:2], f"damp only after {modes}"
    assert loop.last_command.kp.max() == 0.0 and loop.last_command.kd.min() > 0.0
    assert loop.ticks == start + 3

    pubs["reset"].put("{}")
    _until_received(bus, wait_for, 4)
    _ticks(loop, 1, link.service)
    assert loop.safety.latched is None and loop.modes.mode == Mode.PASSIVE


def test_lost_heartbeat_trips_stop_and_a_clean_end_does_not(loop, bus_config):
    clock = [0.0]
    bus = OperatorBus(bus_config, "h1", clock=lambda: clock[0])
    link = OperatorLink(bus)
    bus.receive("heartbeat", b'{"seq": 1}')
    clock[0] = 0.4
    _ticks(loop, 1, link.service)
    assert loop.safety.latched is None
    clock[0] = 0.6  # past the robot config's safety.heartbeat_timeout_s = 0.5
    _ticks(loop, 1, link.service)
    trip = loop.safety.latched
    assert loop.robot.safety.heartbeat_timeout_s == 0.5
    assert (trip.monitor, trip.reaction, trip.threshold) == ("heartbeat_lost", Reaction.STOP, 0.5)
    assert trip.value == pytest.approx(0.6)

    bus.receive("heartbeat", b'{"seq": 2, "end": true}')
    loop.request("reset")
    clock[0] = 10.0
    _ticks(loop, 1, link.service)
    assert loop.safety.latched is None


def test_state_is_published_for_consoles(loop, bus, console, wait_for):
    link = OperatorLink(bus)
    viewer = console("viewer")
    seen = {}
    viewer.declare_subscriber(bus.keys.state("*"), lambda s: seen.setdefault(str(s.key_expr).rsplit("/", 1)[-1],
                                                                               json.loads(s.payload.to_bytes())))
    def tick_and_look():
        _ticks(loop, 1, link.service)
        return {"status", "robot"} <= set(seen)

    assert wait_for(tick_and_look), seen
    st = seen["status"]
    assert st["robot"] == "h1" and st["mode"] == "passive" and st["latched"] is None and st["recording"] is None
    assert len(seen["robot"]["q"]) == len(loop.driver.joint_names) == len(seen["robot"]["joints"])


def _stand_to_hold(loop):
    assert loop.request("stand") is False  # no state yet
    _ticks(loop, 1)
    assert loop.request("stand")
    _ticks(loop, int(loop.robot.stand.standup_s / loop.clock.period) + 2)
    assert loop.modes.mode == Mode.HOLD


def test_estop_damps_on_the_spot_not_one_tick_later(loop, bus_config):
    """An e-stop polled after a tick is written at once: the tick that follows would otherwise
    be the first damped one, and an e-stop that came during the wait would take two periods."""
    bus = OperatorBus(bus_config, "h1")
    link = OperatorLink(bus)
    _stand_to_hold(loop)
    emu = loop.driver.emulator
    loop.tick()  # a tick of its own: the end of a run (loop.run) damps
    assert emu.cmd.kp.max() > 0.0
    bus.receive("estop", b'{"reason": "test"}')
    ticks = loop.ticks
    link.service(loop)
    assert loop.ticks == ticks and loop.modes.mode == Mode.DAMP
    assert emu.cmd.kp.max() == 0.0 and emu.cmd.kd.min() > 0.0  # what the robot now executes
    assert loop.last_command is emu.cmd


def test_estop_configured_as_stop_does_not_damp(policy, bus_config):
    import dataclasses
    robot = load_robot_config("h1")
    robot = dataclasses.replace(robot, safety=dataclasses.replace(robot.safety, reactions={"estop": "stop"}))
    lp, _ = build_emulated_loop(robot, make_terrain("flat"), policy)
    bus = OperatorBus(bus_config, "h1")
    _stand_to_hold(lp)
    bus.receive("estop", b"{}")
    OperatorLink(bus).service(lp)
    assert lp.safety.reaction == Reaction.STOP and lp.modes.mode == Mode.HOLD


def test_reset_forgets_a_console_that_died_and_watches_the_next(loop, bus_config):
    clock = [0.0]
    bus = OperatorBus(bus_config, "h1", clock=lambda: clock[0])
    link = OperatorLink(bus)
    bus.receive("heartbeat", b'{"seq": 1}')  # a teleop that is then killed (no closing heartbeat)
    clock[0] = 0.6
    _ticks(loop, 1, link.service)
    assert loop.safety.latched.monitor == "heartbeat_lost"

    clock[0] = 5.0  # the operator resets (pimd-ctl reset sends no heartbeat)
    bus.receive("reset", b"{}")
    _ticks(loop, 2, link.service)
    assert loop.safety.latched is None, loop.safety.latched  # not heartbeat_lost again at 5 s
    assert loop.request("stand")

    bus.receive("heartbeat", b'{"seq": 1}')  # a new console: watched again
    clock[0] = 5.1
    bus.receive("reset", b"{}")  # a reset while it is alive does not forget it
    _ticks(loop, 1, link.service)
    assert bus.heartbeat_age() == pytest.approx(0.1)
    clock[0] = 5.7
    _ticks(loop, 1, link.service)
    assert loop.safety.latched.monitor == "heartbeat_lost"

"""Errors in the services around the loop (operator link): the robot reacts once, the journal
gets one traceback per error type, not one per tick."""
import asyncio
import logging
import socket

from pimd.daemon_services import DaemonServices, ServicesConfig
from pimd.emulated_run import build_emulated_loop
from pimd.operator_config import OperatorBusConfig
from pimd.safety import FAULT_WARN_EVERY_TICKS, Reaction
from pimd.sdnotify import Notifier
from pimd.terrain import make_terrain


def test_a_broken_operator_link_stops_once_and_logs_one_traceback(robot, stand_policy, caplog):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    loop, _ = build_emulated_loop(robot, make_terrain("flat"), stand_policy)
    cfg = ServicesConfig(operator=OperatorBusConfig(enabled=True, access_rules="", listen=(f"tcp/127.0.0.1:{port}",)))
    with caplog.at_level(logging.WARNING, logger="pimd"), DaemonServices("h1", cfg, Notifier({})) as services:
        def broken():
            raise RuntimeError("link bug")

        services.bus.poll = broken
        asyncio.run(loop.run(2 * FAULT_WARN_EVERY_TICKS + 5, services.on_tick))
    assert [(t.monitor, t.reaction) for t in loop.safety.trips] == [("operator_link_error", Reaction.STOP)]
    failed = [r for r in caplog.records if r.getMessage().startswith("operator link failed")]
    assert [r.exc_info is not None for r in failed] == [True, False, False]
    assert failed[1].getMessage() == f"operator link failed again ({FAULT_WARN_EVERY_TICKS} times): RuntimeError: link bug"


def test_a_recorder_that_cannot_start_does_not_damp_the_robot(robot, stand_policy, tmp_path, monkeypatch, caplog):
    """The recorder is built on the first tick (the joint layout is known then); when it could not
    start (no thread left, the disk gone), the error reached the loop: tick_exception, damp."""
    import dataclasses

    import pimd.daemon_services as services_module
    from pimd.recorder import RecorderConfig

    real = services_module.Recorder

    def recorder(cfg, *a, **kw):
        if cfg.enabled:
            raise RuntimeError("can't start new thread")
        return real(cfg, *a, **kw)

    monkeypatch.setattr(services_module, "Recorder", recorder)
    loop, _ = build_emulated_loop(robot, make_terrain("flat"), stand_policy)
    cfg = ServicesConfig(recording=dataclasses.replace(RecorderConfig(), enabled=True, directory=str(tmp_path)))
    with caplog.at_level(logging.WARNING, logger="pimd"), DaemonServices("h1", cfg, Notifier({})) as services:
        asyncio.run(loop.run(5, services.on_tick))
        assert not services.recorder.recording
    assert loop.safety.trips == [] and loop.modes.mode.value == "passive"
    assert [r.getMessage() for r in caplog.records] == ["recorder not started; running without recording"]

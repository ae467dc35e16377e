"""The services around the loop on the in-process MuJoCo H1 (lockstep): READY once the
robot talks and is in a safe mode, watchdog pings only on ticks without an overrun,
STATUS on mode changes, recording switched on by an operator command, STOPPING at exit."""
import asyncio
import socket

import pytest

from pimd.cli import default_policy
from pimd.daemon_services import DaemonServices, ServicesConfig, load_services_config
from pimd.emulated_run import build_emulated_loop
from pimd.errors import ConfigError
from pimd.operator_config import OperatorBusConfig
from pimd.recorder import RecorderConfig
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.sdnotify import Notifier
from pimd.terrain import make_terrain


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def notify(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    sock.setblocking(False)

    def received() -> list[str]:
        out = []
        while True:
            try:
                out.append(sock.recv(4096).decode())
            except BlockingIOError:
                return out

    # WATCHDOG_USEC=2: a ping is due on every tick, so each withheld one is visible
    yield Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "2"}), received
    sock.close()


def test_ready_watchdog_status_and_recording(tmp_path, notify):
    notifier, received = notify
    loop, _ = build_emulated_loop(load_robot_config("h1"), make_terrain("flat"), load_policy(default_policy("h1")))
    cfg = ServicesConfig(operator=OperatorBusConfig(enabled=True, access_rules="", listen=(f"tcp/127.0.0.1:{_free_port()}",)),
                         recording=RecorderConfig(directory=str(tmp_path / "rec")))
    late_ticks = {10, 11, 12}
    msgs = []

    def on_tick(lp):
        msgs.extend(received())  # a datagram socket queues only a few messages
        if lp.ticks in late_ticks:
            lp.clock.overruns += 1  # as a real-time clock counts a missed deadline
        if lp.ticks == 20:
            services.bus.receive("record", b'{"on": true}')
        if lp.ticks == 30:
            lp.request("stand")
        services.on_tick(lp)

    with DaemonServices("h1", cfg, notifier) as services:
        asyncio.run(loop.run(60, on_tick))
        assert services.recorder.recording
    msgs.extend(received())
    assert notifier.failures == 0
    assert msgs[0] == "READY=1\nSTATUS=mode passive"
    assert msgs[-1] == "STOPPING=1"
    assert msgs.count("WATCHDOG=1") == 60 - len(late_ticks) == services.watchdog.pings
    assert "STATUS=mode standup" in msgs
    assert services.recorder.files and services.recorder.written > 0


def test_without_systemd_or_bus_it_still_records_nothing_and_never_raises(tmp_path):
    loop, _ = build_emulated_loop(load_robot_config("h1"), make_terrain("flat"), load_policy(default_policy("h1")))
    with DaemonServices("h1", ServicesConfig(), Notifier({})) as services:
        asyncio.run(loop.run(5, services.on_tick))
    assert services.bus is None and not services.recorder.recording and services.ready_sent


def test_services_file(tmp_path):
    p = tmp_path / "h1.yaml"
    p.write_text("operator: {enabled: true, access_rules: '', name: h1-lab}\nrecording: {enabled: false, max_files: 3}\n")
    cfg = load_services_config(p)
    assert cfg.operator.name == "h1-lab" and cfg.recording.max_files == 3
    assert DaemonServices("h1", cfg).name == "h1-lab"
    p.write_text("operator: {enabled: true, acl: x}\n")
    with pytest.raises(ConfigError, match=r"h1.yaml: field 'operator.acl': unknown key"):
        load_services_config(p)
    p.write_text("operator: {enabled: true}\n")
    with pytest.raises(ConfigError, match=r"field 'operator.access_rules': the rules identify operators"):
        load_services_config(p)
    with pytest.raises(ConfigError, match="missing.yaml: services config not found"):
        load_services_config(tmp_path / "missing.yaml")


def test_the_emulated_daemon_runs_its_services_as_on_the_robot(tmp_path):
    """`pimd --emulate --services/--record`: the operator's e-stop reaches the emulated robot
    and the run is recorded (run_emulated once took the services and never ran them)."""
    from mcap.reader import make_reader

    from pimd.emulated_run import run_emulated

    bus = OperatorBusConfig(enabled=True, access_rules="", listen=(f"tcp/127.0.0.1:{_free_port()}",))
    cfg = ServicesConfig(operator=bus, recording=RecorderConfig(enabled=True, directory=str(tmp_path / "rec")))
    with DaemonServices("h1", cfg, Notifier({})) as services:
        services.bus.receive("estop", b'{"reason": "drill"}')  # queued as the bus's subscriber queues it
        result = run_emulated(load_robot_config("h1"), make_terrain("flat"), load_policy(default_policy("h1")), 1.0,
                              services=services)
    assert result["final_mode"] == "damp" and result["ticks"] == 50
    assert [t.split("'")[1] for t in result["trips"]] == ["estop:operator"]
    (path,) = services.recorder.files
    with open(path, "rb") as f:
        states = sum(ch.topic == "/state" for _, ch, _ in make_reader(f).iter_messages())
    assert states == 50

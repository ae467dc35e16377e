"""sd_notify against a fake NOTIFY_SOCKET: a real AF_UNIX datagram socket, by path and in
the abstract namespace; the watchdog pings only on ticks that met their deadline."""
import os
import socket
import uuid

import pytest

from pimd.sdnotify import Notifier, Watchdog


@pytest.fixture(params=["path", "abstract"])
def fake_systemd(request, tmp_path):
    """(env, receive): a datagram socket standing in for systemd's notify socket."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if request.param == "path":
        addr = str(tmp_path / "notify.sock")
        sock.bind(addr)
    else:
        name = f"pimd-test-{uuid.uuid4().hex}"
        sock.bind("\0" + name)
        addr = "@" + name
    sock.settimeout(2.0)

    def receive() -> str:
        return sock.recv(4096).decode()

    yield {"NOTIFY_SOCKET": addr}, receive, sock
    sock.close()


def test_messages_reach_the_socket(fake_systemd):
    env, receive, _ = fake_systemd
    n = Notifier(env)
    assert n.enabled
    assert n.ready("standing by in passive")
    assert receive() == "READY=1\nSTATUS=standing by in passive"
    assert n.status("walking\n(two lines)") and receive() == "STATUS=walking (two lines)"
    assert n.watchdog() and receive() == "WATCHDOG=1"
    assert n.stopping() and receive() == "STOPPING=1"
    n.close()


def test_outside_systemd_everything_is_a_no_op():
    n = Notifier({})
    assert not n.enabled and n.watchdog_s is None
    assert not n.ready() and not n.watchdog() and not n.status("x") and not n.stopping()
    Watchdog(n).tick(True)  # no period: nothing to do


def test_a_vanished_socket_fails_quietly(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert not n.ready() and not n.watchdog()
    assert n.failures == 2


@pytest.mark.parametrize("env,expected", [
    ({"WATCHDOG_USEC": "1000000"}, 1.0),
    ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}, 0.5),
    ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}, None),  # meant for another process
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "soon"}, None),
])
def test_watchdog_period_from_the_environment(env, expected):
    assert Notifier(env).watchdog_s == expected


def test_watchdog_pings_at_half_period_only_while_on_time(fake_systemd):
    env, receive, sock = fake_systemd
    t = [0.0]
    wd = Watchdog(Notifier({**env, "WATCHDOG_USEC": "1000000"}), clock=lambda: t[0])
    assert wd.interval == 0.5
    sent = []
    for i in range(150):  # 3 s of 50 Hz ticks; from 1.0 s to 2.0 s every tick is late
        t[0] = i * 0.02
        late = 1.0 <= t[0] < 2.0
        before = wd.pings
        wd.tick(on_time=not late)
        if wd.pings > before:
            sent.append(round(t[0], 2))
    assert sent == [0.0, 0.5, 2.0, 2.5]
    assert wd.withheld == 50
    sock.settimeout(0.5)
    assert [receive() for _ in sent] == ["WATCHDOG=1"] * len(sent)

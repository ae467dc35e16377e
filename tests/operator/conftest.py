"""Real zenoh sessions on 127.0.0.1 (free ports, multicast scouting off) for the operator bus."""
import socket
import time

import pytest

from pimd.cli import default_policy
from pimd.emulated_run import build_emulated_loop
from pimd.operator_bus import OperatorBus
from pimd.operator_config import OperatorBusConfig, UserPassword, console_zenoh_config
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain

import zenoh

PASSWORDS = {"operator": "op-secret", "viewer": "view-secret"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(cond, timeout=5.0):
    """Bounded wait for something another thread or process does; returns cond()'s last value."""
    deadline = time.monotonic() + timeout
    while not (v := cond()) and time.monotonic() < deadline:
        time.sleep(0.01)
    return v


@pytest.fixture
def wait_for():
    return _wait_for


@pytest.fixture
def port():
    return free_port


@pytest.fixture
def credentials(tmp_path):
    """The daemon's dictionary and one password file per user."""
    d = tmp_path / "credentials.txt"
    d.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    files = {}
    for u, p in PASSWORDS.items():
        files[u] = tmp_path / f"{u}.password"
        files[u].write_text(p + "\n")
    return d, files


@pytest.fixture
def bus_config(credentials):
    dictionary, _ = credentials
    return OperatorBusConfig(enabled=True, listen=(f"tcp/127.0.0.1:{free_port()}",),
                             usrpwd=UserPassword(dictionary_file=str(dictionary)))


@pytest.fixture
def bus(bus_config):
    with OperatorBus(bus_config, "h1") as b:
        yield b


@pytest.fixture
def console(bus_config, credentials):
    """console(user) opens a zenoh session as that user (None: no credentials)."""
    _, files = credentials
    opened = []

    def make(user):
        conf = console_zenoh_config(bus_config.listen, user=user or "", password_file=str(files[user]) if user else "")
        s = zenoh.open(conf)
        opened.append(s)
        return s

    yield make
    for s in opened:
        s.close()


@pytest.fixture(scope="module")
def policy():
    """The bundled H1 stand policy (for the in-process daemon the bus drives)."""
    return load_policy(default_policy("h1"))


@pytest.fixture
def loop(policy):
    lp, _ = build_emulated_loop(load_robot_config("h1"), make_terrain("flat"), policy)
    return lp

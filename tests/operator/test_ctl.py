"""`pimd-ctl` against a real operator bus on 127.0.0.1: one-shot commands, status,
teleop from injected keys, identities the daemon refuses, bad flags."""
import itertools
import json
import os
import threading

import pytest

from pimd import ctl
from pimd.operator_commands import EStop, ModeRequest, Record, Reset, Velocity


@pytest.fixture
def ctl_args(bus_config, credentials):
    _, files = credentials

    def make(user, *rest, timeout=2.0):
        who = ["--user", user, "--password-file", str(files[user])] if user else []
        return ["--robot", "h1", "--connect", bus_config.listen[0], "--timeout", str(timeout), *who, *rest]

    return make


def _drain(bus, wait_for, n):
    got = []
    wait_for(lambda: got.extend(bus.poll()) or len(got) >= n)
    return got


def test_one_shot_commands_arrive(bus, ctl_args, wait_for):
    for argv in (["record", "on"], ["record", "off"]):
        assert ctl.main(ctl_args("operator", *argv)) == 0, argv
    assert _drain(bus, wait_for, 2) == [Record(True), Record(False)]


def _fake_daemon(bus, done: threading.Event, latched: str | None, got: list) -> None:
    """A daemon in passive that takes a reset, and a stand only while nothing is latched;
    publishes its status at its state rate. Keeps what it received in `got`."""
    mode = "passive"
    for _ in range(200):  # bounded: at most 10 s
        if done.wait(0.05):
            return
        for c in bus.poll():
            got.append(c)
            if isinstance(c, Reset):
                latched = None
            elif c == ModeRequest("stand") and latched is None:
                mode = "standup"
        bus.publish_state("status", {"robot": "h1", "mode": mode, "latched": latched})


def _with_daemon(bus, latched, argv_list, ctl_args):
    done, got = threading.Event(), []
    t = threading.Thread(target=_fake_daemon, args=(bus, done, latched, got))
    t.start()
    try:
        return [ctl.main(ctl_args("operator", *argv, timeout=1.0)) for argv in argv_list], got
    finally:
        done.set()
        t.join()


def test_mode_and_reset_are_done_when_the_status_shows_them(bus, ctl_args, capsys):
    rcs, got = _with_daemon(bus, "safety trip 'estop:operator'", (["reset"], ["mode", "stand"]), ctl_args)
    assert rcs == [0, 0] and got == [Reset(), ModeRequest("stand")]
    assert capsys.readouterr().err.splitlines() == ["reset: the daemon reports mode passive",
                                                    "mode stand: the daemon reports mode standup"]


def test_a_refused_mode_request_is_exit_1_and_says_what_the_daemon_shows(bus, ctl_args, capsys):
    """The daemon refuses a stand while a trip is latched; the console must not say done."""
    trip = "safety trip 'heartbeat_lost': value 5.1 vs threshold 0.5 -> stop (tick 1131)"
    rcs, got = _with_daemon(bus, trip, (["mode", "stand"],), ctl_args)
    assert rcs == [1] and got == [ModeRequest("stand")]
    assert capsys.readouterr().err.splitlines() == [
        f"pimd-ctl: mode stand not taken: the daemon reports mode passive, latched: {trip} (its log says why)"]


def test_a_walk_with_no_console_watching_says_to_run_teleop(bus, ctl_args, capsys):
    """A one-shot `mode walk` is refused by a daemon that no console watches: the console says so."""
    from pimd.operator_bus import OperatorLink

    class Loop:  # what OperatorLink.apply uses of the control loop
        class safety:
            class cfg:
                heartbeat_timeout_s = 0.5

        def request(self, name):
            raise AssertionError(f"request {name!r} reached the loop")

    done = threading.Event()

    def daemon():
        link = OperatorLink(bus)
        for _ in range(200):  # bounded: at most 10 s
            if done.wait(0.05):
                return
            for c in bus.poll():
                link.apply(Loop(), c)
            bus.publish_state("status", {"robot": "h1", "mode": "hold", "latched": None, "consoles": bus.consoles})

    t = threading.Thread(target=daemon)
    t.start()
    try:
        assert ctl.main(ctl_args("operator", "mode", "walk", timeout=1.0)) == 1
    finally:
        done.set()
        t.join()
    assert capsys.readouterr().err.splitlines() == [
        "pimd-ctl: mode walk not taken: the daemon reports mode hold (no operator console is watching: walk only "
        "with a pimd-ctl teleop running)"]


def test_a_reset_is_not_done_while_the_daemon_still_damps(bus, ctl_args, capsys):
    """A daemon that started in damp (the last run left the robot up) has nothing latched: a reset
    is done once it reports passive, not on the status that still shows damp."""
    done = threading.Event()

    def daemon():
        mode, statuses = "damp", 0
        for _ in range(200):  # bounded: at most 10 s
            if done.wait(0.05):
                return
            got = bus.poll()
            statuses = statuses + 1 if mode == "damp" and any(isinstance(c, Reset) for c in got) or statuses else 0
            if statuses > 3:  # the reset applied a few statuses after it came
                mode = "passive"
            bus.publish_state("status", {"robot": "h1", "mode": mode, "latched": None})

    t = threading.Thread(target=daemon)
    t.start()
    try:
        assert ctl.main(ctl_args("operator", "reset", timeout=2.0)) == 0
    finally:
        done.set()
        t.join()
    assert capsys.readouterr().err.splitlines() == ["reset: the daemon reports mode passive"]


def test_a_stand_refused_in_damp_says_to_reset_first(bus, ctl_args, capsys):
    done = threading.Event()

    def daemon():  # in damp with nothing latched: a start after a run that left the robot up
        for _ in range(200):  # bounded: at most 10 s
            if done.wait(0.05):
                return
            bus.poll()
            bus.publish_state("status", {"robot": "h1", "mode": "damp", "latched": None})

    t = threading.Thread(target=daemon)
    t.start()
    try:
        assert ctl.main(ctl_args("operator", "mode", "stand", timeout=1.0)) == 1
    finally:
        done.set()
        t.join()
    assert capsys.readouterr().err.splitlines() == [
        "pimd-ctl: mode stand not taken: the daemon reports mode damp (leaving damp needs pimd-ctl reset first)"]


def _daemon_status(bus, done: threading.Event) -> None:
    """What the daemon publishes at its state rate: mode hold until an e-stop arrives, then damp."""
    mode = "hold"
    for _ in range(200):  # bounded: at most 10 s
        if done.wait(0.05):
            return
        if any(isinstance(c, EStop) for c in bus.poll()):
            mode = "damp"
        bus.publish_state("status", {"robot": "h1", "mode": mode, "latched": "safety trip 'estop:operator'"
                                     if mode == "damp" else None})


def test_estop_is_done_when_the_daemon_reports_damp(bus, ctl_args, capsys):
    done = threading.Event()
    t = threading.Thread(target=_daemon_status, args=(bus, done))
    t.start()
    try:
        assert ctl.main(ctl_args("operator", "estop", "--reason", "drill", timeout=5.0)) == 0
    finally:
        done.set()
        t.join()
    assert capsys.readouterr().err.strip() == "e-stop applied: mode damp (safety trip 'estop:operator')"


def test_an_estop_that_does_not_show_is_exit_1(bus, ctl_args, capsys):
    """The daemon took the message (the bus queued it) but its status never showed damp."""
    assert ctl.main(ctl_args("operator", "estop", timeout=0.5)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pimd-ctl: pimd for robot 'h1' is alive but did not report mode damp after the e-stop in 0.5 s"]
    assert bus.poll() == [EStop()]


def test_a_viewer_is_told_it_may_not_command(bus, ctl_args, capsys):
    assert ctl.main(ctl_args("viewer", "mode", "walk", timeout=0.3)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not take commands from this identity" in err[0]
    assert bus.poll() == [] and bus.stats().get("received", 0) == 0


def test_no_daemon_is_exit_1(ctl_args, port, capsys):
    argv = ["--robot", "h1", "--connect", f"tcp/127.0.0.1:{port()}", "--timeout", "0.3", "reset"]
    assert ctl.main(argv) == 1
    assert "no pimd for robot 'h1' answered" in capsys.readouterr().err


def test_status_prints_what_the_daemon_publishes(bus, ctl_args, capsys):
    done = threading.Event()

    def publish():
        for _ in range(200):  # bounded: at most 10 s
            if done.wait(0.05):
                return
            bus.publish_state("status", {"robot": "h1", "mode": "hold", "latched": None, "bus": {"accepted": 3}})

    t = threading.Thread(target=publish)
    t.start()
    try:
        assert ctl.main(ctl_args("viewer", "status", "--json")) == 0
        st = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert st["mode"] == "hold"
        assert ctl.main(ctl_args("viewer", "status")) == 0
        out = capsys.readouterr().out
        assert "mode: hold" in out and "accepted=3" in out
    finally:
        done.set()
        t.join()


def test_teleop_from_injected_keys(bus, ctl_args, wait_for):
    r, w = os.pipe()
    os.write(w, b"ww\x1b[A d\x1b")  # forward x3, stop, turn right, Esc
    os.close(w)
    try:
        assert ctl.main(ctl_args("operator", "teleop", "--step", "0.1", "--turn-step", "0.2"), in_fd=r) == 0
    finally:
        os.close(r)
    got = []

    def changes():  # teleop also resends the current velocity at its rate: count changes, not messages
        got.extend(bus.poll())
        return [k for k, _ in itertools.groupby((v.vx, v.vy, v.wz) for v in got if isinstance(v, Velocity))]

    wait_for(lambda: len(changes()) >= 7)
    wait_for(lambda: bus.stats().get("heartbeats", 0) >= 2 and bus.heartbeat_age() is None)
    assert changes() == [
        (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.2, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, -0.2),
        (0.0, 0.0, 0.0)]
    assert bus.heartbeat_age() is None, "teleop ended without telling the daemon"


def test_teleop_estop_key_sends_an_estop(bus, ctl_args, wait_for, capsys):
    r, w = os.pipe()
    os.write(w, b"w!")
    os.close(w)  # end of input ends teleop
    try:
        assert ctl.main(ctl_args("operator", "teleop"), in_fd=r) == 0
    finally:
        os.close(r)
    assert capsys.readouterr().err.splitlines()[-1] == "teleop: end of input, velocity zeroed"
    assert wait_for(lambda: bus.stats().get("accepted", 0) >= 4)
    assert EStop("pimd-ctl teleop") in bus.poll()


def test_keys_decode():
    assert ctl.decode_keys("W\x1b[B\x1bOCa \x1b") == ["w", "down", "right", "a", " ", "esc"]
    s = ctl.TeleopState(step=0.1, turn_step=0.25)
    assert [s.key(k) for k in ("up", "q", "left", "z", "\x03")] == ["changed", "changed", "changed", None, "quit"]
    assert (s.vx, s.vy, s.wz) == (0.1, 0.1, 0.25)


@pytest.mark.parametrize("argv", [["--bogus"], ["mode", "fly"], ["record", "maybe"], [], ["teleop", "--rate", "x"]])
def test_bad_flags_are_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        ctl.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pimd-ctl")


def test_bad_values_are_one_line_and_exit_2(capsys):
    assert ctl.main(["teleop", "--rate", "0"]) == 2
    assert ctl.main(["--user", "operator", "reset"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pimd-ctl: --rate, --step and --turn-step must be positive",
                   "pimd-ctl: --user and --password-file go together"]


@pytest.mark.timeout(30)
def test_teleop_on_a_terminal_restores_it(bus, ctl_args, wait_for):
    import pty
    import termios

    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    rc = []
    t = threading.Thread(target=lambda: rc.append(ctl.main(ctl_args("operator", "teleop"), in_fd=slave)))
    t.start()
    try:  # keys typed once teleop has the terminal in cbreak mode (switching flushes pending input)
        assert wait_for(lambda: not termios.tcgetattr(slave)[3] & termios.ICANON)
        os.write(master, b"w")
        assert wait_for(lambda: Velocity(0.1, 0.0, 0.0) in bus.poll())
    finally:
        os.write(master, b"\x1b")
        t.join(10)
    assert rc == [0]
    assert termios.tcgetattr(slave) == before
    os.close(master)
    os.close(slave)

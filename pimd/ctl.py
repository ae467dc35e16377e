"""`pimd-ctl`: the operator console for a running pimd, over the operator bus.

    pimd-ctl status            the daemon's mode, latched trip, velocity, counters
    pimd-ctl teleop            keyboard: W/S or up/down forward, A/D or left/right turn,
                               Q/E sideways, space stop, ! e-stop, Esc or Ctrl-C quit
    pimd-ctl mode stand|walk|hold|damp   (walk: taken only while a teleop console is watching)
    pimd-ctl estop [--reason TEXT]
    pimd-ctl reset
    pimd-ctl record on|off

Exit status: 0 done, 1 no daemon reached (or it refuses this identity, or its status does not
show a mode request or reset taken), 2 bad usage.
"""
from __future__ import annotations

import json
import os
import select
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable

import zenoh

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError
from pimd.operator_commands import (MODE_NAMES, EStop, Heartbeat, ModeRequest, OperatorCommand, Record, Reset,
                                    Velocity, encode_command)
from pimd.operator_config import Keys, TlsFiles, console_zenoh_config

DEFAULT_CONNECT = "tcp/127.0.0.1:7448"
HEARTBEAT_HZ = 5.0
# a mode request is taken once the daemon's status shows one of these modes
TAKEN = {"stand": ("standup", "hold"), "walk": ("walk",), "hold": ("hold",), "damp": ("damp",)}


class Unreachable(PimdError):
    """No daemon answered, or it does not take commands from us: exit 1."""


def parser() -> OneLineParser:
    env = os.environ.get
    p = OneLineParser(prog="pimd-ctl", description="Operator console for a running pimd (zenoh operator bus).")
    p.add_argument("--robot", default=env("PIMD_ROBOT", "h1"), help="robot name on the bus (pimd/<robot>/...; env PIMD_ROBOT)")
    p.add_argument("--connect", action="append", help=f"zenoh endpoint of the daemon, repeatable (env PIMD_CONNECT; default {DEFAULT_CONNECT})")
    p.add_argument("--user", default=env("PIMD_USER", ""), help="zenoh username (env PIMD_USER)")
    p.add_argument("--password-file", default=env("PIMD_PASSWORD_FILE", ""), help="file holding the password (env PIMD_PASSWORD_FILE)")
    p.add_argument("--tls-ca", default=env("PIMD_TLS_CA", ""), help="CA certificate for mutual TLS (env PIMD_TLS_CA)")
    p.add_argument("--tls-cert", default=env("PIMD_TLS_CERT", ""), help="this console's certificate (env PIMD_TLS_CERT)")
    p.add_argument("--tls-key", default=env("PIMD_TLS_KEY", ""), help="this console's private key (env PIMD_TLS_KEY)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the daemon (default 2)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser)
    s = sub.add_parser("status", help="print the daemon's status")
    s.add_argument("--json", action="store_true", help="one JSON object")
    t = sub.add_parser("teleop", help="drive from the keyboard")
    t.add_argument("--rate", type=float, default=10.0, help="velocity messages per second (default 10)")
    t.add_argument("--step", type=float, default=0.1, help="m/s per key press (default 0.1)")
    t.add_argument("--turn-step", type=float, default=0.2, help="rad/s per key press (default 0.2)")
    m = sub.add_parser("mode", help="request a mode")
    m.add_argument("name", choices=MODE_NAMES)
    e = sub.add_parser("estop", help="emergency stop: damp every joint (latched until reset); "
                                         "exit 0 once the daemon reports mode damp")
    e.add_argument("--reason", default="", help="logged by the daemon")
    sub.add_parser("reset", help="clear a latched safety trip (leaves damp for passive)")
    r = sub.add_parser("record", help="switch recording on or off")
    r.add_argument("state", choices=("on", "off"))
    return p


@dataclass
class Console:
    """A zenoh session to one robot's daemon."""

    session: zenoh.Session
    keys: Keys
    timeout: float
    # the name its heartbeats carry: the daemon watches each console on its own
    name: str = field(default_factory=lambda: f"pimd-ctl-{uuid.uuid4().hex[:12]}")

    def ensure_alive(self) -> None:
        replies = self.session.liveliness().get(self.keys.alive, timeout=self.timeout)
        if not any(r.ok is not None for r in replies):
            raise Unreachable(f"no pimd for robot '{self.keys.robot}' answered: not running, not reachable, "
                              "or these credentials are refused")

    def publisher(self, topic: str) -> zenoh.Publisher:
        """Waits (bounded) until the daemon's command subscriber is visible: the access rules
        show it only to operators, so not seeing it means this identity may not command."""
        pub = self.session.declare_publisher(self.keys.cmd(topic))
        deadline = time.monotonic() + self.timeout
        while not pub.matching_status.matching:
            if time.monotonic() >= deadline:
                raise Unreachable(f"pimd for robot '{self.keys.robot}' does not take commands from this identity "
                                  "(see its access rules)")
            time.sleep(0.01)
        return pub

    def send(self, cmd: OperatorCommand | Heartbeat, pubs: dict[str, zenoh.Publisher] | None = None) -> None:
        topic, payload = encode_command(cmd)
        pub = pubs.get(topic) if pubs is not None else None
        if pub is None:
            pub = self.publisher(topic)
            if pubs is not None:
                pubs[topic] = pub
        pub.put(payload)

    def status(self, until: Callable[[dict], bool] = lambda st: True, missing: str = "sent no status") -> dict:
        """The first status the daemon publishes for which `until` holds; Unreachable after the timeout."""
        got: list[dict] = []
        done = threading.Event()

        def on_sample(sample: zenoh.Sample) -> None:
            if not done.is_set():
                try:
                    st = json.loads(sample.payload.to_bytes())
                except ValueError:
                    return
                if isinstance(st, dict) and until(st):
                    got.append(st)
                    done.set()

        sub = self.session.declare_subscriber(self.keys.state("status"), on_sample)
        try:
            if not done.wait(self.timeout):
                raise Unreachable(f"pimd for robot '{self.keys.robot}' is alive but {missing} in {self.timeout:g} s")
        finally:
            sub.undeclare()
        return got[0]


def open_console(args) -> Console:
    tls = None
    if args.tls_ca or args.tls_cert or args.tls_key:
        if not (args.tls_ca and args.tls_cert and args.tls_key):
            raise PimdError("--tls-ca, --tls-cert and --tls-key go together")
        tls = TlsFiles(args.tls_ca, args.tls_cert, args.tls_key)
    if bool(args.user) != bool(args.password_file):
        raise PimdError("--user and --password-file go together")
    connect = tuple(args.connect or os.environ.get("PIMD_CONNECT", DEFAULT_CONNECT).split(","))
    try:  # a malformed --connect endpoint fails in the settings already, not only at open
        session = zenoh.open(console_zenoh_config(connect, user=args.user, password_file=args.password_file, tls=tls))
    except zenoh.ZError as e:
        raise PimdError(f"zenoh session refused its settings (--connect {','.join(connect)}): "
                        f"{' '.join(str(e).split())[:200]}") from None
    return Console(session, Keys(args.robot), args.timeout)


# --- keyboard -----------------------------------------------------------------------
ARROWS = {"\x1b[A": "up", "\x1b[B": "down", "\x1b[C": "right", "\x1b[D": "left",
          "\x1bOA": "up", "\x1bOB": "down", "\x1bOC": "right", "\x1bOD": "left"}
QUIT_KEYS = ("esc", "\x03", "\x04")  # Esc, Ctrl-C, Ctrl-D


def decode_keys(data: str) -> list[str]:
    """Split terminal input into keys: arrow escape sequences become 'up'/'down'/..., a
    lone escape becomes 'esc', anything else one character each (lower-cased)."""
    keys: list[str] = []
    i = 0
    while i < len(data):
        seq = data[i:i + 3]
        if seq in ARROWS:
            keys.append(ARROWS[seq])
            i += 3
        elif data[i] == "\x1b":
            keys.append("esc")
            i += 1
        else:
            keys.append(data[i].lower())
            i += 1
    return keys


@dataclass
class TeleopState:
    step: float
    turn_step: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def key(self, k: str) -> str | None:
        """Apply one key; returns 'quit', 'estop', 'changed' or None (key ignored)."""
        if k in QUIT_KEYS:
            return "quit"
        if k == "!":
            self.vx = self.vy = self.wz = 0.0
            return "estop"
        moves = {"w": ("vx", 1), "up": ("vx", 1), "s": ("vx", -1), "down": ("vx", -1),
                 "a": ("wz", 1), "left": ("wz", 1), "d": ("wz", -1), "right": ("wz", -1),
                 "q": ("vy", 1), "e": ("vy", -1)}
        if k == " ":
            self.vx = self.vy = self.wz = 0.0
            return "changed"
        if k not in moves:
            return None
        axis, sign = moves[k]
        step = self.turn_step if axis == "wz" else self.step
        setattr(self, axis, round(getattr(self, axis) + sign * step, 6))
        return "changed"

    @property
    def velocity(self) -> Velocity:
        return Velocity(self.vx, self.vy, self.wz)


class RawTerminal:
    """cbreak mode (keys without Enter, no echo) while teleop runs; nothing on a non-tty."""

    def __init__(self, fd: int):
        self.fd = fd
        self.saved = None

    def __enter__(self) -> "RawTerminal":
        if os.isatty(self.fd):
            import termios
            import tty
            self.saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc) -> None:
        if self.saved is not None:
            import termios
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)


def teleop(console: Console, in_fd: int, rate_hz: float, step: float, turn_step: float,
           show: Callable[[str], None] = lambda line: None) -> None:
    """Sends the velocity on every change and at `rate_hz`, heartbeats at HEARTBEAT_HZ; ends
    on a quit key or end of input with a zero velocity and a closing heartbeat."""
    pubs: dict[str, zenoh.Publisher] = {}
    state = TeleopState(step, turn_step)
    seq = 0
    console.send(Heartbeat(seq, console=console.name), pubs)
    console.send(state.velocity, pubs)
    next_vel = next_beat = time.monotonic()
    with RawTerminal(in_fd):
        show("teleop: W/S forward, A/D turn, Q/E sideways, space stop, ! e-stop, Esc quit")
        try:
            while True:
                now = time.monotonic()
                if now >= next_beat:
                    seq += 1
                    console.send(Heartbeat(seq, console=console.name), pubs)
                    next_beat = now + 1.0 / HEARTBEAT_HZ
                if now >= next_vel:
                    console.send(state.velocity, pubs)
                    next_vel = now + 1.0 / rate_hz
                ready, _, _ = select.select([in_fd], [], [], max(0.0, min(next_vel, next_beat) - time.monotonic()))
                if not ready:
                    continue
                data = os.read(in_fd, 64).decode(errors="replace")
                if not data:  # end of input: a pipe that closed, or no terminal (stdin /dev/null)
                    show("teleop: end of input, velocity zeroed")
                    return
                for k in decode_keys(data):
                    what = state.key(k)
                    if what == "quit":
                        return
                    if what == "estop":
                        console.send(EStop("pimd-ctl teleop"), pubs)
                        show("e-stop sent")
                    if what in ("changed", "estop"):
                        console.send(state.velocity, pubs)
                        next_vel = time.monotonic() + 1.0 / rate_hz
                        show(f"vx={state.vx:+.2f} m/s  vy={state.vy:+.2f} m/s  wz={state.wz:+.2f} rad/s")
        finally:
            console.send(Velocity(0.0, 0.0, 0.0), pubs)
            console.send(Heartbeat(seq + 1, end=True, console=console.name), pubs)


def confirm(console: Console, cmd: ModeRequest | Reset) -> str:
    """Waits for the daemon's status to show `cmd` taken: the daemon refuses a stand or walk while
    a trip is latched (or before the robot or the terrain heights are there), and says why only in
    its own log. Unreachable (exit 1) names the mode and trip the status shows instead."""
    if isinstance(cmd, ModeRequest):
        what, taken = f"mode {cmd.name}", lambda st: st.get("mode") in TAKEN[cmd.name]
    else:
        # damp without a latched trip (a start after a run that left the robot up) is not yet reset either
        what, taken = "reset", lambda st: st.get("latched") is None and st.get("mode") != "damp"
    seen: list[dict] = []
    try:
        st = console.status(lambda st: seen.append(st) or taken(st), f"did not show the {what} taken")
    except Unreachable:
        if not seen:
            raise
        last = seen[-1]
        latched = f", latched: {last['latched']}" if last.get("latched") else ""
        why = "(its log says why)"
        if cmd == ModeRequest("walk") and last.get("mode") == "hold" and not last.get("latched") and not last.get("consoles"):
            why = "(no operator console is watching: walk only with a pimd-ctl teleop running)"
        elif last.get("mode") == "damp":
            why = "(leaving damp needs pimd-ctl reset first)"
        raise Unreachable(f"{what} not taken: the daemon reports mode {last.get('mode')}{latched} {why}") from None
    return f"{what}: the daemon reports mode {st.get('mode')}"


def _show_status(st: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(st))
        return
    for k in ("robot", "mode", "latched", "velocity", "tick", "overruns", "heartbeat_age", "consoles", "recording"):
        print(f"{k:>14}: {st.get(k)}")
    bus = st.get("bus") or {}
    print(f"{'bus':>14}: " + (", ".join(f"{k}={v}" for k, v in sorted(bus.items())) or "-"))


def run(args, in_fd: int | None, out: Callable[[str], None]) -> int:
    if args.command == "teleop" and not (args.rate > 0 and args.step > 0 and args.turn_step > 0):
        raise PimdError("--rate, --step and --turn-step must be positive")
    if not args.timeout > 0:
        raise PimdError(f"--timeout must be positive, got {args.timeout}")
    console = open_console(args)
    try:
        console.ensure_alive()
        if args.command == "status":
            _show_status(console.status(), args.json)
        elif args.command == "teleop":
            teleop(console, sys.stdin.fileno() if in_fd is None else in_fd, args.rate, args.step, args.turn_step, out)
        elif args.command == "estop":
            console.send(EStop(args.reason))
            # exit 0 means the robot damps: the daemon's own status says so, not only the bus
            st = console.status(lambda st: st.get("mode") == "damp", "did not report mode damp after the e-stop")
            out(f"e-stop applied: mode damp ({st.get('latched')})")
        elif args.command in ("mode", "reset"):
            cmd = ModeRequest(args.name) if args.command == "mode" else Reset()
            console.send(cmd)
            out(confirm(console, cmd))
        else:
            console.send(Record(args.state == "on"))
        return 0
    finally:
        console.session.close()


def main(argv: list[str] | None = None, in_fd: int | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return run(args, in_fd, lambda line: print(line, file=sys.stderr, flush=True))
    except Unreachable as e:
        print(f"pimd-ctl: {e}", file=sys.stderr)
        return 1
    except PimdError as e:
        print(f"pimd-ctl: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `pimd-ctl status | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())

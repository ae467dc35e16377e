"""How late the daemon's first ticks come on the real robot's code path: `pimd-emulate --robot
h1` in its own process, `pimd --endpoints` in this one with recording on in its services file
(as the systemd service runs), the real-time clock wrapped to time every wake-up against its
deadline. Prints, per run (each a fresh daemon process), the largest lateness over the first
`--startup-ticks` ticks and after them, the start-up's late ticks (overruns), Python's garbage
collections in it, and the trips.

    python bench/startup_latency.py [--runs 5] [--seconds 4] [--json]
"""
from __future__ import annotations

import argparse
import contextlib
import gc
import io
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pimd.argparse_oneline import OneLineParser
from pimd.clock import RealtimeClock

START_S = 60.0


class TimedClock(RealtimeClock):
    """Each wait's wake-up minus the deadline it waited for (the first has none: it sets it)."""

    lateness: list[float] = []
    late: list[bool] = []  # the clock's own verdict: an overrun counted at this wake-up

    async def wait(self) -> None:
        target, overruns = self._deadline, self.overruns
        await super().wait()
        if target is not None:
            TimedClock.lateness.append(self.now() - target)
            TimedClock.late.append(self.overruns != overruns)


class GcPauses:
    """Python's garbage collections while the loop runs: (generation, seconds, ticks so far)."""

    def __init__(self):
        self.pauses: list[tuple[int, float, int]] = []
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.pauses.append((info["generation"], time.perf_counter() - self._t0, len(TimedClock.lateness)))


def one_run(seconds: float, startup_ticks: int, folder: Path) -> dict:
    import pimd.hardware_run
    from pimd.cli import main

    endpoints, services = folder / "endpoints.json", folder / "services.yaml"
    services.write_text(f"recording: {{enabled: true, directory: {folder / 'rec'}}}\n")
    emu = subprocess.Popen([sys.executable, "-P", "-m", "pimd.drivers.emulate_cli", "--robot", "h1",
                            "--write-endpoints", str(endpoints), "--duration", "120"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + START_S
        while not endpoints.exists() and emu.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        pimd.hardware_run.RealtimeClock = TimedClock
        TimedClock.lateness, TimedClock.late = [], []
        gc_pauses = GcPauses()
        gc.callbacks.append(gc_pauses)
        out = folder / "summary.json"
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf):
                rc = main(["--robot", "h1", "--endpoints", str(endpoints), "--services", str(services),
                           "--duration", str(seconds), "--sequence", "stand@1", "--json"])
        finally:
            gc.callbacks.remove(gc_pauses)
        summary = json.loads(buf.getvalue().strip().splitlines()[-1])
        out.write_text(json.dumps(summary))
    finally:
        emu.send_signal(signal.SIGTERM)
        try:
            emu.wait(timeout=30)
        except subprocess.TimeoutExpired:
            emu.kill()
            emu.wait()
    late = TimedClock.lateness
    first, rest = late[:startup_ticks], late[startup_ticks:]
    return {"rc": rc, "startup_late_max_ms": round(1e3 * max(first, default=0.0), 2),
            "later_late_max_ms": round(1e3 * max(rest, default=0.0), 2),
            "startup_late_ticks": [i + 1 for i, x in enumerate(TimedClock.late[:startup_ticks]) if x],
            "startup_gc_max_ms": round(1e3 * max((d for _, d, k in gc_pauses.pauses if k < startup_ticks), default=0.0), 2),
            "gc_gen2": [(k, round(1e3 * d, 2)) for g, d, k in gc_pauses.pauses if g == 2],
            "trips": summary["trips"], "final_mode": summary["final_mode"]}


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--startup-ticks", type=int, default=50, help="the ticks that count as the start-up (1 s)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--one-run", action="store_true", help=argparse.SUPPRESS)  # each run is a fresh daemon process
    args = p.parse_args()
    if args.one_run:
        with tempfile.TemporaryDirectory() as d:
            print(json.dumps(one_run(args.seconds, args.startup_ticks, Path(d))))
        return
    runs = []
    for i in range(args.runs):
        out = subprocess.run([sys.executable, __file__, "--one-run", "--seconds", str(args.seconds), "--startup-ticks",
                              str(args.startup_ticks)], capture_output=True, text=True, timeout=START_S + 120)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        runs.append(r)
        print(f"run {i + 1}: start-up late max {r['startup_late_max_ms']} ms (late ticks {r['startup_late_ticks']}), "
              f"after it {r['later_late_max_ms']} ms; longest gc pause in the start-up {r['startup_gc_max_ms']} ms, "
              f"full collections (tick, ms) {r['gc_gen2']}; final mode {r['final_mode']}; trips {r['trips']}", flush=True)
    worst = max(r["startup_late_max_ms"] for r in runs)
    print(f"largest start-up tick lateness over {len(runs)} runs: {worst} ms; runs with a trip: "
          f"{sum(bool(r['trips']) for r in runs)}")
    if args.json:
        print(json.dumps({"runs": runs, "startup_late_max_ms": worst}))


if __name__ == "__main__":
    main()

"""`pimd --robot h1 --endpoints FILE` against `pimd-emulate --robot h1` on loopback, as two
processes: stand up, hold 10 s, damp; the same summary as the in-process emulated run."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from wire_emulation import pimd_emulate


DURATION_S = 13.0
SEQUENCE = "stand@0.5,damp@12.5"


def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def pimd(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", "h1", *args, "--json"],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(180)
def test_pimd_against_pimd_emulate(tmp_path):
    with pimd_emulate("h1", tmp_path) as emulator:
        t0 = time.monotonic()
        run = pimd("--endpoints", str(emulator.endpoints), "--duration", str(DURATION_S), "--sequence", SEQUENCE,
                   timeout=DURATION_S + 60)
        wire_s = time.monotonic() - t0
    assert emulator.exit_code == 0  # serve() stopped, wrote the summary
    assert run.returncode == 0, run.stderr[-2000:]
    wire = last_json(run.stdout)
    truth = emulator.truth()
    baseline_run = pimd("--emulate", "--duration", str(DURATION_S), "--sequence", SEQUENCE, timeout=120)
    assert baseline_run.returncode == 0, baseline_run.stderr[-2000:]
    baseline = last_json(baseline_run.stdout)
    print(f"wire run {wire_s:.2f} s wall for {DURATION_S} s; driver {wire['driver']}; emulator {truth}")

    # the same summary keys as an emulated run
    assert set(wire) == set(baseline) and wire["transport"] == "zenoh"
    for key in ("robot", "variant", "policy", "policy_kind", "backend", "ticks"):
        assert wire[key] == baseline[key], key
    assert wire["final_mode"] == "damp"
    assert [m["mode"] for m in wire["modes"]] == ["standup", "hold", "damp"] == [m["mode"] for m in baseline["modes"]]

    # the wire itself: every command arrived, none rejected, the exit damping among them
    drv = wire["driver"]
    assert drv["rejected"] == dict.fromkeys(drv["rejected"], 0) and drv["tick_zero"] == 0 and drv["accepted"] > 0
    assert drv["publish_errors"] == 0 and drv["bad_commands"] == 0
    assert truth["lowcmd_received"] == drv["sent"] and truth["commands"] > 0
    assert truth["lowcmd_rejected"] == dict.fromkeys(truth["lowcmd_rejected"], 0)
    # damping from the damp request on (~25 ticks; a few less when the machine is busy), then
    # kept up on exit: stop_damping_s 0.5 s every 0.02 s = 26 sends
    damp_ticks, stop_sends = round((DURATION_S - 12.5) / 0.02), 26
    assert truth["lowcmd_damping"] >= stop_sends + damp_ticks // 2, truth
    assert not truth["hoist_attached"]  # the hoist lowered the robot and let go, seconds before the damp

    # Standing on its own until the damp: the daemon's tilt monitor (IMU over the wire) saw no fall.
    # (The emulator's base_height_min / max_tilt also cover the damped robot sagging after the
    # run, until the emulator is stopped, so they cannot tell.)
    assert wire["trips"] == [] and not wire["fell"], (
        f"trips over the wire: {wire['trips']}; in-process emulated run: fell={baseline['fell']} {baseline['trips']}")
    assert wire["modes"][-1]["why"] == "operator" and baseline["modes"][-1]["why"] == "operator"

"""`pimd --robot gr1 --endpoints FILE` against `pimd-emulate --robot gr1 --imu hipnuc` as two
processes, over FSA-UDP and over CAN (slcan on pseudo-terminals), the IMU as the robot's HiPNUC
unit (0x91 frames at 500 Hz on a pseudo-terminal): stand up, hold 10 s, damp; the same summary
as the in-process emulated run, and the emulated robot (closed-chain ankles) stood."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from wire_emulation import pimd_emulate

DURATION_S = 13.0
SEQUENCE = "stand@0.5,damp@12.5"
CLEAN = {"fsa-udp": ("short", "trailing", "nan", "implausible", "unknown_source", "send_errors"),
         "can": ("short", "long", "unknown_id", "error_frames", "bus_errors", "command_clamped")}


def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def pimd(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", "gr1", *args, "--json"],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def baseline() -> dict:
    run = pimd("--emulate", "--duration", str(DURATION_S), "--sequence", SEQUENCE, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    return last_json(run.stdout)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("transport", ["fsa-udp", "can"])
def test_pimd_against_pimd_emulate(tmp_path, baseline, transport):
    with pimd_emulate("gr1", tmp_path, "--transport", transport, "--imu", "hipnuc") as emulator:
        served = emulator.served()
        assert served["transport"] == transport and all(
            ep["ip"].startswith("127.") for ep in served.get("actuators", {}).values())
        assert served["imu"]["kind"] == "hipnuc" and served["imu"]["device"].startswith("/dev/pts/")
        run = pimd("--endpoints", str(emulator.endpoints), "--duration", str(DURATION_S), "--sequence", SEQUENCE,
                   timeout=DURATION_S + 60)
    assert emulator.exit_code == 0  # serve() stopped, wrote the summary
    assert run.returncode == 0, run.stderr[-2000:]
    wire = last_json(run.stdout)
    truth = emulator.truth()
    print(f"{transport}: overruns {wire['overruns']}; driver {wire['driver']}; emulator {truth}")

    # the same summary as the in-process emulated run
    assert set(wire) == set(baseline) and wire["transport"] == transport
    for key in ("robot", "variant", "policy", "policy_kind", "backend", "ticks"):
        assert wire[key] == baseline[key], key
    assert [m["mode"] for m in wire["modes"]] == ["standup", "hold", "damp"] == [m["mode"] for m in baseline["modes"]]
    assert wire["final_mode"] == "damp" and wire["modes"][-1]["why"] == "operator"
    assert wire["trips"] == [] and not wire["fell"], wire["trips"]

    # the wire: nothing garbled either way, no loss long enough to matter, ankles in reach
    drv = wire["driver"]
    assert drv["transport"] == transport and {k: drv[k] for k in CLEAN[transport]} == dict.fromkeys(CLEAN[transport], 0)
    assert drv["timeout_streaks"] == 0 and drv["bad_commands"] == 0 and drv["ankle_clamped"] == 0
    assert drv["replies"] > 0.95 * 32 * wire["ticks"]
    imu = drv["imu"]  # the serial IMU: clean frames, about ten a tick (500 Hz against 50 Hz; a busy machine lags)
    assert imu["bad_crc"] == imu["bad_length"] == imu["bad_values"] == imu["read_errors"] == 0
    assert imu["frames"] > 3 * wire["ticks"] and imu["timeouts"] < 0.05 * wire["ticks"]
    assert truth["imu_frames"] >= imu["frames"]
    assert truth["commands"] > 0 and not truth["hoist_attached"]  # lowered and let go, seconds before the damp
    assert truth["max_tilt_controlled"] < 0.2  # stood while the joints held a pose (the robot falls once disabled)
    if transport == "fsa-udp":
        assert truth["rejected"] == 0 and truth["enables"] == 32 and truth["enabled_at_exit"] == 0  # disabled on exit
    else:
        assert truth["rejected_lines"] == 0 and truth["enter"] == 32 and truth["motor_mode_at_exit"] == 0

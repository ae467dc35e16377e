"""The shipped unit: required settings present, and `systemd-analyze verify` clean on an
instance (ExecStart pointed at an executable that exists here, as verify requires)."""
import configparser
import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pimd.robot_config import load_robot_config

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "pimd@.service"
ENV = UNIT.with_name("pimd.env")


def _section(name: str) -> dict[str, str]:
    cp = configparser.ConfigParser(strict=False, interpolation=None, comment_prefixes=("#", ";"))
    cp.optionxform = str
    cp.read_string(UNIT.read_text())
    return dict(cp[name])


def _service() -> dict[str, str]:
    return _section("Service")


def test_unit_has_the_settings_the_daemon_relies_on():
    s = _service()
    expected = {"Type": "notify", "NotifyAccess": "main", "Restart": "on-failure", "CPUSchedulingPolicy": "fifo",
                "LimitMEMLOCK": "infinity", "EnvironmentFile": "/etc/pimd/%i.env", "StandardOutput": "journal",
                "StandardError": "journal", "KillSignal": "SIGINT",
                # the daemon alone gets the stop signal (it closes its perception processes), and a
                # watchdog timeout ends through the same damping exit, not SIGABRT
                "KillMode": "mixed", "WatchdogSignal": "SIGINT"}
    assert {k: s.get(k) for k in expected} == expected
    assert s["WatchdogSec"].endswith("s") and 1 <= int(s["CPUSchedulingPriority"]) <= 99
    # the figures docs/operating.md gives: a 1 s watchdog, SCHED_FIFO 80, 3 tries in 2 minutes, 30 s to
    # start, SIGKILL 5 s after the stop signal
    figures = {"WatchdogSec": "1s", "CPUSchedulingPriority": "80", "Restart": "on-failure", "TimeoutStartSec": "30s",
               "TimeoutStopSec": "5s"}
    assert {k: s.get(k) for k in figures} == figures
    unit = _section("Unit")
    assert (unit["StartLimitBurst"], unit["StartLimitIntervalSec"]) == ("3", "120")
    assert int(s["LimitRTPRIO"]) >= int(s["CPUSchedulingPriority"])
    assert "--robot %i" in s["ExecStart"]


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_unit_lets_the_processes_beside_the_loop_take_their_scheduling(robot):
    """They start SCHED_OTHER (reset on fork) and set the robot config's `scheduling:` themselves: the
    unit's limits must allow each real-time priority and each nice fallback, all below the loop."""
    s = _service()
    cfg = load_robot_config(robot).scheduling
    tasks = [getattr(cfg, f.name) for f in dataclasses.fields(cfg)]
    assert s["CPUSchedulingResetOnFork"] == "true"
    for t in tasks:
        assert t.priority < int(s["CPUSchedulingPriority"]) <= int(s["LimitRTPRIO"])
        assert int(s["LimitNICE"]) <= t.nice  # LimitNICE is given as the lowest nice value allowed


def test_env_example_sets_the_daemon_arguments():
    lines = [ln for ln in ENV.read_text().splitlines() if ln and not ln.startswith("#")]
    assert all("=" in ln for ln in lines)
    assert any(ln.startswith("PIMD_ARGS=") for ln in lines)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_is_clean(tmp_path):
    text = UNIT.read_text()
    exec_start = next(ln for ln in text.splitlines() if ln.startswith("ExecStart="))
    binary = exec_start.split("=", 1)[1].split()[0]
    copy = tmp_path / UNIT.name
    copy.write_text(text.replace(binary, str(Path(sys.executable).resolve()), 1))
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(tmp_path / "pimd@h1.service")],
                       capture_output=True, text=True, timeout=60)
    # verify exits 0 on unknown keys or bad values, so any line it prints about the unit is a failure
    complaints = [ln for ln in (r.stdout + r.stderr).splitlines() if "pimd@" in ln]
    assert r.returncode == 0 and complaints == [], r.stdout + r.stderr

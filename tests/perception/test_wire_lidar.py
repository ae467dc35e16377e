"""`pimd --endpoints FILE` with a perceptive policy against `pimd-emulate`, which serves the
simulated Mid-360 over SDK2 on loopback beside the robot's own face (H1: zenoh; GR-1: FSA over
UDP, the sensor on the head, moved by the measured neck joints): the daemon's Mid-360 driver,
KISS-ICP process and elevation map feed the policy's heights through stand-up, hold and walk
with no perception trip. The walk is asked until it is taken: it is refused until the first
usable map (gravity aligns only once the standing robot is steady, seconds after the stand-up on
a loaded machine).

Where real-time scheduling is permitted, both sides run as on a robot: pimd as its systemd unit
starts it (SCHED_FIFO 80, reset on fork: its threads and processes set the robot config's
`scheduling:` themselves), the emulator as the robot's own hardware, which no process on the robot's
computer competes with (SCHED_FIFO 70, every thread). With CPU-bound processes on every core beside
it, the perception then keeps up (docs/operating.md, "Scheduling")."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from wire_emulation import pimd_emulate

from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.robot_config import load_robot_config

DURATION_S = 18.0
SEQUENCE = "stand@0.5,walk@8,walk@12,walk@15"


def fifo(priority: int, reset_on_fork: bool):
    def set_it() -> None:
        flag = os.SCHED_RESET_ON_FORK if reset_on_fork else 0
        os.sched_setscheduler(0, os.SCHED_FIFO | flag, os.sched_param(priority))

    return set_it


REAL_TIME = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                            "os.sched_param(80))"], capture_output=True).returncode == 0
AS_THE_UNIT = fifo(80, reset_on_fork=True) if REAL_TIME else None  # systemd/pimd@.service
AS_HARDWARE = fifo(70, reset_on_fork=False) if REAL_TIME else None


@pytest.mark.timeout(180)
@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_perceptive_policy_over_the_wire_lidar(tmp_path, robot):
    policy = quiet_pim_artifacts(load_robot_config(robot), tmp_path / f"{robot}_pim")[0]
    with pimd_emulate(robot, tmp_path, preexec_fn=AS_HARDWARE) as emulator:
        lidar = emulator.served()["lidar"]
        assert lidar["discovery_addr"][0] == "127.0.0.1" and lidar["host_ip"] == "127.0.0.1"
        run = subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", robot, "--endpoints",
                              str(emulator.endpoints), "--policy", str(policy), "--duration", str(DURATION_S),
                              "--sequence", SEQUENCE, "--json"], capture_output=True, text=True, timeout=DURATION_S + 60,
                             preexec_fn=AS_THE_UNIT)
    assert emulator.exit_code == 0
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    truth = emulator.truth()
    assert out["policy_kind"] == "pim" and out["final_mode"] == "walk", (out["modes"], out["trips"], out["heights"])
    assert [m["mode"] for m in out["modes"]] == ["standup", "hold", "walk"]
    heights = out["heights"]
    assert out["trips"] == [], (out["trips"], heights)  # no perception_stale / perception_invalid / odometry_jump
    if REAL_TIME:
        assert heights["scheduling"] == "fifo 50", heights["scheduling"]
    assert heights["source"] == "perception" and heights["worker_alive"]
    assert heights["samples"] >= round((DURATION_S - 6.0) / 0.02)  # every tick from the hold on
    assert heights["age_s"] < 0.3 and heights["valid_fraction"] > 0.9, heights
    assert heights["frames"] > 50, heights  # ~10 Hz over the run
    assert truth["lidar_streaming"] and truth["lidar_packets_sent"] > 1000, truth

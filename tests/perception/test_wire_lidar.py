"""`pimd --endpoints FILE` with a perceptive policy against `pimd-emulate`, which serves the
simulated Mid-360 over SDK2 on loopback beside the robot's own face (H1: zenoh; GR-1: FSA over
UDP, the sensor on the head, moved by the measured neck joints): the daemon's Mid-360 driver,
KISS-ICP process and elevation map feed the policy's heights through stand-up, hold and walk
with no perception trip. The walk is asked until it is taken: it is refused until the first
usable map (gravity aligns only once the standing robot is steady, seconds after the stand-up on
a loaded machine)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from wire_emulation import pimd_emulate

from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.robot_config import load_robot_config

DURATION_S = 18.0
SEQUENCE = "stand@0.5,walk@8,walk@12,walk@15"


@pytest.mark.timeout(180)
@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_perceptive_policy_over_the_wire_lidar(tmp_path, robot):
    policy = quiet_pim_artifacts(load_robot_config(robot), tmp_path / f"{robot}_pim")[0]
    with pimd_emulate(robot, tmp_path) as emulator:
        lidar = emulator.served()["lidar"]
        assert lidar["discovery_addr"][0] == "127.0.0.1" and lidar["host_ip"] == "127.0.0.1"
        run = subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", robot, "--endpoints",
                              str(emulator.endpoints), "--policy", str(policy), "--duration", str(DURATION_S),
                              "--sequence", SEQUENCE, "--json"], capture_output=True, text=True, timeout=DURATION_S + 60)
    assert emulator.exit_code == 0
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    truth = emulator.truth()
    assert out["policy_kind"] == "pim" and out["final_mode"] == "walk", out
    assert [m["mode"] for m in out["modes"]] == ["standup", "hold", "walk"]
    assert out["trips"] == [], out["trips"]  # no perception_stale / perception_invalid / odometry_jump
    heights = out["heights"]
    assert heights["source"] == "perception" and heights["worker_alive"]
    assert heights["samples"] >= round((DURATION_S - 6.0) / 0.02)  # every tick from the hold on
    assert heights["age_s"] < 0.3 and heights["valid_fraction"] > 0.9, heights
    assert heights["frames"] > 50, heights  # ~10 Hz over the run
    assert truth["lidar_streaming"] and truth["lidar_packets_sent"] > 1000, truth

"""Sim-to-sim: another MJCF as the emulated robot (--world-model), matched by joint, actuator and
base names, while the daemon keeps its own model (box soles) for its kinematics."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import pytest

from pimd.drivers.mujoco_world import bundled_model
from pimd.emulated_run import run_emulated
from pimd.errors import ConfigError
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain

POLICIES = Path(__file__).resolve().parents[2] / "config" / "policies"


def capsule_footed_h1(path: Path, rename: tuple[str, str] | None = None) -> Path:
    """Our H1 with menagerie-style feet: each box sole replaced by two capsules along x (r 0.02, y +-0.02,
    x -0.05..0.15, bottom 0.07 below the ankle axis), optionally one joint (and its motor) renamed."""
    spec = mujoco.MjSpec.from_file(str(bundled_model("h1")))
    for side in ("left", "right"):
        spec.delete(spec.geom(f"{side}_sole"))
        foot = spec.body(f"{side}_ankle_link")
        for y in (-0.02, 0.02):
            foot.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0, 0], fromto=[-0.03, y, -0.05, 0.13, y, -0.05],
                          contype=1, conaffinity=0, friction=[1.0, 0.005, 0.0001])
    if rename is not None:  # a vendor's spelling: the joint and its motor
        spec.joint(rename[0]).name = rename[1]
        motor = spec.actuator(rename[0])
        motor.name, motor.target = rename[1], rename[1]
    path.write_text(spec.to_xml())
    return path


def test_stand_policy_stands_on_a_capsule_footed_h1(tmp_path: Path) -> None:
    world = capsule_footed_h1(tmp_path / "h1_capsules.xml")
    m = mujoco.MjModel.from_xml_path(str(world))
    feet = {m.body(f"{s}_ankle_link").id for s in ("left", "right")}
    assert {int(m.geom_type[g]) for g in range(m.ngeom) if m.geom_bodyid[g] in feet} == {int(mujoco.mjtGeom.mjGEOM_CAPSULE)}
    robot = load_robot_config("h1")
    result = run_emulated(robot, make_terrain("flat"), load_policy(POLICIES / "h1_stand.onnx"), 20.0,
                          heights="ground-truth", world_model=world)
    assert not result["fell"] and result["final_mode"] == "walk" and result["trips"] == []
    assert result["base_height_min"] > 0.9 and abs(result["distance_x"]) < 0.05


def test_a_world_model_without_a_config_joint_is_one_line_and_exit_2(tmp_path: Path) -> None:
    world = capsule_footed_h1(tmp_path / "h1_renamed.xml", rename=("left_knee_joint", "left_knee"))
    with pytest.raises(ConfigError, match="h1_renamed.xml: model has no joint 'left_knee_joint'"):
        run_emulated(load_robot_config("h1"), make_terrain("flat"), load_policy(POLICIES / "h1_stand.onnx"), 1.0,
                     world_model=world)
    run = subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", "h1", "--emulate", "--world-model", str(world),
                          "--duration", "1"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "has no joint 'left_knee_joint'" in lines[0], run.stderr
    run = subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", "h1", "--world-model", str(world)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--world-model" in run.stderr and "needs --emulate" in run.stderr
    run = subprocess.run([sys.executable, "-P", "-m", "pimd.drivers.emulate_cli", "--robot", "h1", "--world-model", str(world),
                          "--duration", "1", "--lidar", "off"], capture_output=True, text=True, timeout=120)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and "has no joint 'left_knee_joint'" in lines[0], run.stderr


def test_pimd_eval_runs_its_trials_on_the_world_model(tmp_path: Path, capsys) -> None:
    import json

    from pimd.eval_cli import main as pimd_eval

    world = capsule_footed_h1(tmp_path / "h1_capsules.xml")
    assert pimd_eval(["--robot", "h1", "--world-model", str(world), "--trials", "2", "--jobs", "2", "--time", "3",
                      "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["trials"] == 2 and row["falls"] == 0 and row["trips"] == {} and row["timeouts"] == 2  # it stands
    bad = capsule_footed_h1(tmp_path / "h1_renamed.xml", rename=("left_knee_joint", "left_knee"))
    assert pimd_eval(["--robot", "h1", "--world-model", str(bad), "--trials", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "h1_renamed.xml: model has no joint 'left_knee_joint'" in err[0]

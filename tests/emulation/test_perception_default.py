"""The daemon's default height source for a perceptive policy is the LiDAR pipeline (simulated
Mid-360, KISS-ICP, elevation map): through the hoist, the stand-up (GR-1's head and waist move
the sensor) and into walk without a perception trip."""
import pytest

from pimd.cli import main
from pimd.emulated_run import run_emulated
from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.perception.pipeline import PerceptionPipeline
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain


@pytest.mark.parametrize("robot", ["gr1", "h1"])
def test_perception_is_the_default_through_stand_up_into_walk(robot, tmp_path, monkeypatch):
    cfg = load_robot_config(robot)
    policy = load_policy(quiet_pim_artifacts(cfg, tmp_path / f"{robot}_pim")[0])
    seen = {}
    real = PerceptionPipeline.lockstep.__func__

    def lockstep(cls, *a, **kw):  # keep the pipeline for its stats
        seen["pipe"] = real(cls, *a, **kw)
        return seen["pipe"]

    monkeypatch.setattr(PerceptionPipeline, "lockstep", classmethod(lockstep))
    res = run_emulated(cfg, make_terrain("flat"), policy, 5.5)
    assert res["trips"] == [] and not res["fell"] and res["final_mode"] == "walk", res
    st = seen["pipe"].stats()
    assert st["joint_updates"] > 200 and st["bad_joints"] == 0  # the mount followed the measured joints
    assert st["valid_fraction"] >= 0.9 and st["frames_mapped"] >= 20


def test_ground_truth_heights_are_an_emulation_option(capsys):
    assert main(["--robot", "h1", "--heights", "ground-truth", "--duration", "1"]) == 2
    assert "--heights ground-truth is an emulation option" in capsys.readouterr().err

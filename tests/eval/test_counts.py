"""pimd-eval's verdicts on forced outcomes: a fall, a trip, a crossed goal line. Every trial runs
the daemon's real loop on the in-process MuJoCo H1 (its bundled stand policy stands, it does not
walk: a shove or an injected fault decides these trials)."""
import dataclasses
import json

import numpy as np
import pytest

from fault_injectors import FaultyPolicy
from pimd.eval_cli import main
from pimd.eval_stats import tally
from pimd.eval_trial import Conditions, run_trial
from pimd.terrain import make_terrain

STILL = Conditions(start_x=0.0, start_y=0.0, start_yaw=0.0, friction=1.0, noise_seed=1, pushes=(), push_n=0.0)
# 80 N forward for 0.2 s, half a second into the walk: the standing H1 sways forward 5 cm in 0.3 s, then
# topples (the stand policy does not step)
SHOVE = dataclasses.replace(STILL, pushes=((0.5, 0.0),), push_n=80.0)


def _flat(goal_x: float):
    return dataclasses.replace(make_terrain("flat"), goal_x=goal_x)


def _nan_actions(policy):
    """A diverging network: every action NaN from the first walk tick."""
    faulty = FaultyPolicy(policy)
    faulty.action_fault = lambda raw: np.full_like(raw, np.nan)
    return faulty


def _stop_on_nan(robot):
    return dataclasses.replace(robot, safety=dataclasses.replace(robot.safety, reactions={"nan": "stop"}))


def _trial(robot, policy, goal_x=8.0, conditions=STILL, walk_s=3.0):
    return run_trial(robot, _flat(goal_x), policy, conditions, velocity=(0.0, 0.0, 0.0), walk_s=walk_s,
                     heights="ground-truth")


def test_crossing_the_goal_is_a_success_and_the_same_shove_short_of_it_a_fall(h1, h1_stand):
    crossed = _trial(h1, h1_stand, goal_x=0.05, conditions=SHOVE)
    assert crossed.outcome == "success" and crossed.first_trip is None, crossed
    assert crossed.distance_x >= 0.05 and 0.5 < crossed.walked_s < 1.5  # it ended at the crossing
    short = _trial(h1, h1_stand, conditions=SHOVE)
    assert short.outcome == "fall" and short.distance_x > 0.3, short
    standing = _trial(h1, h1_stand, goal_x=0.05)
    assert standing.outcome == "timeout" and standing.walked_s == pytest.approx(3.0, abs=0.03), standing
    figures = tally([crossed, short, standing], vx=0.0)
    assert (figures["successes"], figures["falls"], figures["timeouts"], figures["tripped"]) == (1, 1, 1, 0)
    assert figures["ci95"] == [pytest.approx(0.0615, abs=1e-4), pytest.approx(0.7923, abs=1e-4)]  # Wilson, 1 of 3


def test_a_forced_trip_counts_under_its_kind(h1, h1_stand):
    """The loop stops the robot on a NaN action (reaction 'stop' here): it stands, the trial is a trip.
    With the default reaction (damp) the limp robot falls: a fall, the trip still counted by kind."""
    stopped = _trial(_stop_on_nan(h1), _nan_actions(h1_stand))
    assert stopped.outcome == "trip" and stopped.first_trip == "nan_action", stopped
    damped = _trial(h1, _nan_actions(h1_stand))
    assert damped.outcome == "fall" and damped.first_trip == "nan_action", damped
    figures = tally([stopped, damped], vx=0.0)
    assert figures["trips"] == {"nan_action": 2}
    assert (figures["successes"], figures["falls"], figures["tripped"], figures["timeouts"]) == (0, 1, 1, 0)
    # tripped on the first walk tick: no walk time without a fault, no velocity to compare
    assert stopped.mean_vx is None and damped.mean_vx is None and figures["velocity_error"] is None


def test_a_crossing_after_a_trip_is_no_success(h1, h1_stand):
    tripped = _trial(_stop_on_nan(h1), _nan_actions(h1_stand), goal_x=0.05, conditions=SHOVE)
    assert tripped.distance_x > 0.05 and tripped.first_trip == "nan_action"
    assert tripped.outcome in ("trip", "fall") and tripped.outcome != "success", tripped


def _last_json(capsys) -> tuple[dict, list[str]]:
    cap = capsys.readouterr()
    return json.loads(cap.out.strip().splitlines()[-1]), cap.err.strip().splitlines()


def test_pimd_eval_counts_a_forced_fall(capsys):
    """Pushes of 3000 N (600 N*s) topple the standing robot: every trial a fall, none a success."""
    assert main(["--robot", "h1", "--trials", "2", "--push", "3000", "--time", "4", "--jobs", "1", "--json"]) == 0
    out, err = _last_json(capsys)
    assert (out["trials"], out["successes"], out["falls"], out["success_rate"]) == (2, 0, 2, 0.0)
    assert sum(out["trips"].values()) == 2 and out["ci95"] == [0.0, pytest.approx(0.6576, abs=1e-4)]
    assert out["robot"] == "h1" and out["terrain"] == "flat" and out["policy"].endswith("h1_stand.onnx")
    # not a terminal: one line per trial on stderr
    assert [line.split(":")[1].strip() for line in err] == ["flat trial 1/2", "flat trial 2/2"], err
    assert all(": fall (" in line for line in err), err


def test_pimd_eval_counts_a_forced_trip_in_parallel_processes(nan_policy_file, capsys):
    """An exported network whose actions are NaN, trials in two worker processes: each a nan_action trip."""
    assert main(["--robot", "h1", "--policy", str(nan_policy_file), "--trials", "2", "--time", "2", "--jobs", "2",
                 "--json"]) == 0
    out, _ = _last_json(capsys)
    assert out["trips"] == {"nan_action": 2} and out["successes"] == 0 and out["jobs"] == 2
    assert out["falls"] + out["tripped"] == 2


def test_several_terrains_give_one_object_per_terrain(capsys):
    assert main(["--robot", "h1", "--terrain", "flat", "--terrain", "platform", "--trials", "1", "--time", "0.5",
                 "--jobs", "1", "--json"]) == 0
    out, _ = _last_json(capsys)
    assert set(out) == {"robot", "policy", "terrains", "jobs", "wall_s"}
    assert [t["terrain"] for t in out["terrains"]] == ["flat", "platform"]
    keys = {"robot", "policy", "terrain", "trials", "successes", "success_rate", "ci95", "falls", "trips",
            "velocity_error"}
    assert all(keys <= set(t) for t in out["terrains"])
    assert out["terrains"][1]["goal_x"] == pytest.approx(make_terrain("platform").goal_x, abs=1e-3)


def test_a_perceptive_policy_walks_on_the_lidar_pipelines_heights(h1, tmp_path, capsys):
    """The walk request waits for usable heights from the simulated Mid-360 + KISS-ICP map, as in pimd."""
    from pimd.export.quiet_policy import quiet_pim_artifacts

    onnx, _ = quiet_pim_artifacts(h1, tmp_path / "h1_quiet")
    assert main(["--robot", "h1", "--policy", str(onnx), "--terrain", "stairs_up", "--heights", "perception",
                 "--trials", "1", "--time", "1", "--jobs", "1", "--json"]) == 0
    out, _ = _last_json(capsys)
    assert out["heights"] == "perception" and (out["timeouts"], out["trips"]) == (1, {}), out
    assert out["velocity_error"] is not None  # it walked (a network with near-zero output: it stands)

"""A recurrent, clocked policy that drives some joints and holds the others, through the daemon's
loop on the emulated H1: each walk ramps to the policy's pose, then starts at phase 0 from zero
state; the held joints get the policy's hold targets and gains; the stand keeps the config's pose."""
import asyncio
import math

import numpy as np
import pytest

from foreign_policies import DEPLOY_REAL, UnitreeFormLSTM, scripted
from pimd.emulated_run import build_emulated_loop
from pimd.export.cli import main as export
from pimd.modes import Mode
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain


@pytest.fixture(scope="module")
def walker(tmp_path_factory):
    d = tmp_path_factory.mktemp("walker")
    pt = scripted(UnitreeFormLSTM(), d / "motion.pt", action_gain=0.02)
    (d / "deploy.yaml").write_text(DEPLOY_REAL)
    assert export([str(pt), "--from", "unitree-rl-gym", "--deploy-config", str(d / "deploy.yaml"), "--robot", "h1",
                   "-o", str(d / "walker"), "--check", "1"]) == 0
    return d / "walker"


@pytest.mark.parametrize("suffix", [".onnx", ".pt"])
def test_each_walk_starts_the_clock_and_the_memory_afresh(walker, suffix):
    robot = load_robot_config("h1")
    policy = load_policy(walker.with_suffix(suffix))
    c = policy.contract
    loop, emu = build_emulated_loop(robot, make_terrain("flat"), policy)
    clock_at = sum(t.dim for t in c.obs_terms[:-1])  # the gait clock is the last term
    # walk while the hoist still holds the robot (a random network does not balance it)
    script = {25: "stand", 130: "walk", 175: "hold", 190: "walk"}
    seen = []  # per walk tick: (walk start tick, observation, raw action)

    def on_tick(lp):
        if lp.modes.mode == Mode.WALK:
            seen.append((lp.modes.history[-1][0], lp.observer.history[0].copy(), lp.observer.last_action.copy()))
        if lp.ticks in script:
            assert lp.request(script[lp.ticks]), script[lp.ticks]
    asyncio.run(loop.run(235, on_tick))
    assert loop.safety.latched is None and loop.modes.mode == Mode.WALK and emu.hoist.attached
    starts = sorted({s for s, _, _ in seen})
    assert len(starts) == 2
    ramp = round(robot.stand.walk_ramp_s / c.dt)  # ticks to the policy's pose before its first step
    fresh = load_policy(walker.with_suffix(suffix))
    for start in starts:
        walk = [(obs, act) for s, obs, act in seen if s == start]
        assert all(not act.any() for _, act in walk[:ramp])  # no step in the ramp
        walk = walk[ramp:]
        for k, (obs, _) in enumerate(walk[:30]):  # phase = (k dt mod 0.8) / 0.8 at the k-th walk tick
            a = 2 * math.pi * math.fmod(k * c.dt, c.gait_period) / c.gait_period
            assert obs[clock_at:clock_at + 2] == pytest.approx([math.sin(a), math.cos(a)], abs=1e-6)
        fresh.reset()  # zero state: what the loop's policy must give on the walk's first observations
        for obs, act in walk[:5]:
            assert np.abs(fresh.act(obs) - act).max() < 1e-5
    assert len([1 for s, _, _ in seen if s == starts[1]]) > 5


def test_held_joints_and_the_walk_pose_are_the_policys(walker):
    robot = load_robot_config("h1")
    policy = load_policy(walker.with_suffix(".onnx"))
    loop, _ = build_emulated_loop(robot, make_terrain("flat"), policy)
    hw = list(loop.driver.joint_names)
    commands = {}

    def on_tick(lp):
        commands.setdefault(lp.modes.mode, []).append(lp.last_command)
        if lp.ticks == 25:
            lp.request("stand")
        if lp.ticks == 130:  # on the hoist still: a random network does not balance the robot
            lp.request("walk")
    asyncio.run(loop.run(160, on_tick))
    hold, walk = commands[Mode.HOLD][-1], commands[Mode.WALK]
    ramp = round(robot.stand.walk_ramp_s / policy.contract.dt)
    knee, shoulder, torso = (hw.index(j) for j in ("left_knee_joint", "left_shoulder_roll_joint", "torso_joint"))
    assert hold.q[knee] == pytest.approx(robot.default_pose["left_knee_joint"]) == 0.8  # the stand: the config's
    ramped = [c.q[knee] for c in walk[:ramp]]  # to the policy's pose, with stand gains
    assert ramped[-1] == pytest.approx(0.3) and all(a >= b for a, b in zip(ramped, ramped[1:]))
    assert walk[0].kp[knee] == robot.stand.kp["left_knee_joint"] and walk[ramp - 1].q[shoulder] == pytest.approx(0.1)
    stepping = walk[ramp]
    assert stepping.q[shoulder] == pytest.approx(0.1) and stepping.kp[shoulder] == 100.0 and stepping.kd[shoulder] == 2.0
    assert stepping.kp[torso] == 300.0 and stepping.kd[torso] == 3.0 and stepping.kp[knee] == 200.0


def test_a_recording_of_the_walk_is_a_parity_sequence(walker, tmp_path, capsys):
    """pimd --record's /observation topic, fed back to pimd-export --recorded: the recurrent
    network's state carried over the recorded steps."""
    import json

    from pimd.cli import main as pimd

    pt_source = walker.parent / "motion.pt"
    assert pimd(["--robot", "h1", "--emulate", "--policy", str(walker.with_suffix(".onnx")), "--duration", "4",
                 "--sequence", "stand@0.5,walk@2.6", "--record", str(tmp_path / "rec")]) == 0
    mcap = next((tmp_path / "rec").glob("*.mcap"))
    assert export([str(pt_source), "--from", "unitree-rl-gym", "--deploy-config", str(walker.parent / "deploy.yaml"),
                   "--robot", "h1", "-o", str(tmp_path / "again"), "--check", "1", "--recorded", str(mcap)]) == 0
    recorded = json.loads((tmp_path / "again.parity.json").read_text())["sources"]["recorded"]
    assert recorded["samples"] >= 50 and recorded["max_abs_diff"]["onnx"] <= 1e-5
    capsys.readouterr()

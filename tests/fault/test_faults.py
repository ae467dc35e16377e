"""Every safety monitor's fault, injected in emulation at a random tick (seeded) while the H1
stands (hold) and while it walks: the reaction, its latency in ticks, no exception out of the
loop, the robot in hold or damp at the end (never limp), the cause in the log with value and
threshold, latched until an operator reset.

Latency = (first tick whose output shows the reaction) - (first tick in which the fault
condition holds as the monitor defines it: the injection tick, or for thresholds over time
(state age, streaks, tilt, heartbeat age) the tick in which the threshold is crossed)."""
from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest

from fault_harness import Harness, fmt
from fault_injectors import set_imu, set_joint, stale
from pimd.drivers.base import Fault
from pimd.modes import Mode
from pimd.observation import yaw_of
from pimd.operator_bus import OperatorBus, OperatorLink
from pimd.operator_config import OperatorBusConfig
from pimd.safety import Reaction

SEEDS = (1, 2, 3)
MAX_LATENCY = 2  # ticks, from the issue
NAN, INF = float("nan"), float("inf")
ARMS_TORSO = ("torso_joint", "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
              "left_elbow_joint", "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
              "right_elbow_joint")
CHATTER_JOINTS = ("torso_joint", "left_shoulder_pitch_joint", "right_shoulder_pitch_joint")


def _at_injection(h: Harness, k: int) -> int:
    return k


def _noted(key: str) -> Callable[[Harness], float]:
    return lambda h: h.notes[key]


@dataclass(frozen=True)
class Case:
    name: str
    monitor: str  # the trip expected first; h.notes["monitor"] when the injection picks a joint
    reaction: Reaction
    inject: Callable[[Harness, np.random.Generator], None]  # runs between ticks k-1 and k
    clear: Callable[[Harness], None]
    threshold: Callable[[Harness], float]  # what the log line must show as the threshold
    condition: Callable[[Harness, int], int | None] = _at_injection  # (h, k) -> tick the condition holds
    policy_path: bool = False  # reaches the robot only through the policy: standing, walk is requested later
    perceptive: bool = False  # needs the height-sampling policy
    setup: Callable[[Harness], None] | None = None
    window: int = 25  # ticks run after the injection (and after the walk request)


# --- injections ------------------------------------------------------------------
def clear_state(h: Harness) -> None:
    h.driver.state_fault = None


def nan_in(field: str, index: int, value: float) -> Callable[[Harness, np.random.Generator], None]:
    fault = set_joint(field, index, value) if field in ("q", "dq") else set_imu(field, index, value)

    def inject(h: Harness, rng: np.random.Generator) -> None:
        h.driver.state_fault = fault

    return inject


def stale_condition(h: Harness, k: int) -> int | None:
    """The last state arrived in tick k-1: the first tick older than the timeout."""
    t0 = h.records[k - 1].t
    return h.first_tick(k, lambda r: r.t - t0 > h.robot.safety.state_timeout_s)


def beyond_joint_limit(h: Harness, rng: np.random.Generator) -> None:
    names = h.driver.joint_names
    i = int(rng.integers(len(names)))
    lim, m = h.robot.limits[names[i]], h.robot.safety.joint_limit_margin
    thr = lim.upper + m if rng.random() < 0.5 else lim.lower - m
    h.notes.update(monitor=f"joint_limit:{names[i]}", threshold=thr)
    h.driver.state_fault = set_joint("q", i, thr + 0.05 * np.sign(thr - 0.5 * (lim.upper + lim.lower)))


def beyond_joint_velocity(h: Harness, rng: np.random.Generator) -> None:
    names = h.driver.joint_names
    i = int(rng.integers(len(names)))
    thr = h.robot.limits[names[i]].velocity * h.robot.safety.joint_velocity_factor
    h.notes.update(monitor=f"joint_velocity:{names[i]}", threshold=thr)
    h.driver.state_fault = set_joint("dq", i, float(rng.choice([-1.5, 1.5])) * thr)


def encoder_offset(h: Harness, rng: np.random.Generator) -> None:
    """A slipped encoder on the torso or an arm: the hold controller asks for saturated torque."""
    names = h.driver.joint_names
    options = []
    for j in ARMS_TORSO:
        lim = h.robot.limits[j]
        off = 1.3 * lim.effort / h.robot.stand.kp[j]
        options += [(j, s * off) for s in (-1, 1) if lim.lower < h.robot.default_pose[j] + s * off < lim.upper]
    j, off = options[int(rng.integers(len(options)))]
    i = names.index(j)
    h.notes.update(monitor=f"torque_saturation:{j}")

    def fault(s):
        return set_joint("q", i, s.q[i] + off)(s)

    h.driver.state_fault = fault


def chattering_policy(h: Harness, rng: np.random.Generator) -> None:
    """The network's output for one joint flips between its extremes every tick."""
    j = CHATTER_JOINTS[int(rng.integers(len(CHATTER_JOINTS)))]
    i = h.policy.contract.joint_names.index(j)
    clip = h.policy.contract.action_clip
    h.notes.update(monitor=f"torque_saturation:{j}")

    def fault(raw: np.ndarray) -> np.ndarray:
        out = raw.copy()
        out[i] = clip if h.policy.calls % 2 else -clip
        return out

    h.policy.action_fault = fault


def push(h: Harness, rng: np.random.Generator) -> None:
    """A shove forward or back, hard enough to topple it before the ankles saturate for long
    (a slower tip-over trips torque_saturation first, also damp)."""
    h.emu.push((rng.choice([-1.0, 1.0]) * rng.uniform(400.0, 700.0), 0.0, 0.0), ticks=10)


def crouch_in_state(h: Harness, rng: np.random.Generator) -> None:
    """Knees folded and hips flexed in the measured state (a wrong calibration after a restart)."""
    names = h.driver.joint_names
    idx = [names.index(f"{s}_{j}_joint") for s in ("left", "right") for j in ("hip_pitch", "knee")]
    h.driver.state_fault = set_joint("q", idx, np.array([0.8, 2.0, 0.8, 2.0]))


def resized_state(field: str, extra: int) -> Callable[[Harness, np.random.Generator], None]:
    """A driver that hands over `field` ('q', 'dq' or the IMU's 'quat') `extra` values longer
    (negative: shorter) than the robot has: the tick's compiled loops must never see it."""
    def fault(s):
        arr = s.imu.quat if field == "quat" else getattr(s, field)
        arr = np.resize(arr, len(arr) + extra)
        if field == "quat":
            return dataclasses.replace(s, imu=dataclasses.replace(s.imu, quat=arr))
        return dataclasses.replace(s, **{field: arr})

    def inject(h: Harness, rng: np.random.Generator) -> None:
        h.driver.state_fault = fault

    return inject


def scaled_quat(scale: float) -> Callable[[Harness, np.random.Generator], None]:
    """An IMU quaternion that is no rotation (zero: reads as upright, so no tilt check would fire)."""
    def inject(h: Harness, rng: np.random.Generator) -> None:
        h.driver.state_fault = lambda s: dataclasses.replace(s, imu=dataclasses.replace(s.imu, quat=s.imu.quat * scale))

    return inject


def resized_action(extra: int) -> Callable[[Harness, np.random.Generator], None]:
    """A network whose output is `extra` values longer (negative: shorter) than its contract's actions."""
    def inject(h: Harness, rng: np.random.Generator) -> None:
        h.policy.action_fault = lambda raw: np.resize(raw, len(raw) + extra)

    return inject


def heights_fault(**values: float) -> Callable[[Harness, np.random.Generator], None]:
    def inject(h: Harness, rng: np.random.Generator) -> None:
        for k, v in values.items():
            setattr(h.heights, k, v)

    return inject


def late_clock(on: bool) -> Callable:
    def switch(h: Harness, *_) -> None:
        h.clock.late = on

    return switch


def late_one_in(n: int) -> Callable:
    def switch(h: Harness, *_) -> None:
        h.clock.late_every = n

    return switch


def window_full(h: Harness, k: int) -> int | None:
    """The first tick whose last overrun_window_ticks ticks hold overrun_window_late late ones."""
    cfg, recs = h.robot.safety, h.records
    return h.first_tick(k, lambda r: r.overruns - recs[max(r.tick - cfg.overrun_window_ticks, 0)].overruns
                        >= cfg.overrun_window_late)


def driver_fault(kind: str, source: str, value: float) -> Callable[[Harness, np.random.Generator], None]:
    def inject(h: Harness, rng: np.random.Generator) -> None:
        h.driver.faults.append(Fault(source, kind, value, f"injected {kind}"))

    return inject


def raising_driver(h: Harness, rng: np.random.Generator) -> None:
    def fault(s):
        raise RuntimeError("injected driver bug")

    h.driver.state_fault = fault


def heartbeats(via_bus: bool) -> Callable[[Harness], None]:
    """An operator console that sends a heartbeat between every two ticks while `beating`,
    checked as the daemon would: through OperatorLink.service (bus) or Safety.check_heartbeat."""

    def setup(h: Harness) -> None:
        h.notes.update(beating=True, last=0.0)
        bus = link = None
        if via_bus:
            bus = OperatorBus(OperatorBusConfig(), h.robot.robot, clock=h.loop.clock.now)
            link = OperatorLink(bus)
        limit = h.robot.safety.heartbeat_timeout_s

        def tick(h: Harness) -> None:
            now = h.loop.clock.now()
            if h.notes["beating"]:
                h.notes["last"] = now
                if via_bus:
                    bus.receive("heartbeat", json.dumps({"seq": h.next_tick}).encode())
            if now - h.notes["last"] > limit:
                h.notes.setdefault("lost_at", h.next_tick)
            if via_bus:
                link.service(h.loop)
            else:
                h.loop.safety.check_heartbeat(now - h.notes["last"], h.loop.ticks)

        h.every_tick.append(tick)

    return setup


def beating(on: bool) -> Callable:
    def switch(h: Harness, *_) -> None:
        h.notes["beating"] = on

    return switch


def operator_link(h: Harness) -> None:
    h.notes["bus"] = bus = OperatorBus(OperatorBusConfig(), h.robot.robot, clock=h.loop.clock.now)
    link = OperatorLink(bus)
    h.every_tick.append(lambda h: link.service(h.loop))


def nothing(h: Harness) -> None:
    pass


def zero(h: Harness) -> float:
    return 0.0


def configured(name: str) -> Callable[[Harness], float]:
    return lambda h: getattr(h.robot.safety, name)


CASES = [
    Case("state_stale", "state_stale", Reaction.DAMP, lambda h, r: setattr(h.driver, "state_fault", stale), clear_state,
         configured("state_timeout_s"), stale_condition),
    Case("nan_state_q", "nan_state_q", Reaction.DAMP, nan_in("q", 3, NAN), clear_state, zero),
    Case("inf_state_dq", "nan_state_dq", Reaction.DAMP, nan_in("dq", 7, INF), clear_state, zero),
    Case("nan_imu_quat", "nan_imu_quat", Reaction.DAMP, nan_in("quat", 0, NAN), clear_state, zero),
    Case("inf_imu_gyro", "nan_imu_gyro", Reaction.DAMP, nan_in("gyro", 2, -INF), clear_state, zero),
    # a driver hands the loop a NaN velocity (poll_operator, applied after the tick's write)
    Case("nan_observation", "nan_observation", Reaction.DAMP,
         lambda h, r: h.driver.operator.append(("velocity", (NAN, 0.0, 0.0))),
         lambda h: h.driver.operator.append(("velocity", tuple(h.velocity))), zero,
         lambda h, k: k + 1),
    Case("nan_action", "nan_action", Reaction.DAMP,
         lambda h, r: setattr(h.policy, "action_fault", lambda raw: np.full_like(raw, NAN)),
         lambda h: setattr(h.policy, "action_fault", None), zero, policy_path=True),
    Case("joint_limit", "joint_limit", Reaction.DAMP, beyond_joint_limit, clear_state, _noted("threshold")),
    Case("joint_velocity", "joint_velocity", Reaction.DAMP, beyond_joint_velocity, clear_state, _noted("threshold")),
    Case("torque_saturation_encoder", "torque_saturation", Reaction.DAMP, encoder_offset, clear_state,
         configured("torque_saturation_ticks"), lambda h, k: h.saturation_streak_tick(k), window=45),
    Case("torque_saturation_policy", "torque_saturation", Reaction.DAMP, chattering_policy,
         lambda h: setattr(h.policy, "action_fault", None), configured("torque_saturation_ticks"),
         lambda h, k: h.saturation_streak_tick(k), policy_path=True, window=45),
    Case("fall_tilt_push", "fall_tilt", Reaction.DAMP, push, nothing, configured("max_tilt_rad"),
         lambda h, k: h.first_tick(k, lambda r: r.tilt > h.robot.safety.max_tilt_rad), window=90),
    Case("base_height", "base_height", Reaction.DAMP, crouch_in_state, clear_state, configured("base_height_min")),
    Case("perception_stale", "perception_stale", Reaction.STOP, heights_fault(age_s=1.0),
         lambda h: h.heights.clear(), configured("perception_max_age_s"), perceptive=True),
    Case("perception_invalid", "perception_invalid", Reaction.STOP, heights_fault(valid_fraction=0.2),
         lambda h: h.heights.clear(), configured("perception_min_valid"), perceptive=True),
    Case("odometry_jump", "odometry_jump", Reaction.STOP, heights_fault(pose_jump_m=0.6),
         lambda h: h.heights.clear(), configured("odometry_jump_m"), perceptive=True),
    # a registration sliding at 1.5 m/s under a standing robot: it makes no jump
    Case("odometry_velocity", "odometry_velocity", Reaction.STOP, heights_fault(velocity_xy=(1.5, 0.0)),
         lambda h: h.heights.clear(), configured("odometry_velocity_error_mps"),
         lambda h, k: k + h.robot.safety.odometry_velocity_ticks - 1, perceptive=True, window=45),
    Case("overrun_streak", "overrun_streak", Reaction.DAMP, late_clock(True), late_clock(False),
         configured("overrun_streak_ticks"), lambda h, k: h.first_tick(k, lambda r: r.late_streak >= h.robot.safety.overrun_streak_ticks)),
    # one late tick in three: never two in a row, so only the window sees it
    Case("overrun_window", "overrun_window", Reaction.DAMP, late_one_in(3), late_one_in(0),
         configured("overrun_window_late"), window_full, window=90),
    Case("driver_bus_error", "driver_bus_error:inj:can0", Reaction.DAMP, driver_fault("bus_error", "inj:can0", 1.0),
         nothing, zero),
    Case("driver_timeout_streak", "driver_timeout_streak:inj:fsa", Reaction.DAMP,
         driver_fault("timeout_streak", "inj:fsa", 5.0), nothing, zero),
    Case("heartbeat_lost", "heartbeat_lost", Reaction.STOP, beating(False), beating(True),
         configured("heartbeat_timeout_s"), lambda h, k: h.notes.get("lost_at"), setup=heartbeats(via_bus=False),
         window=45),
    Case("heartbeat_lost_bus", "heartbeat_lost", Reaction.STOP, beating(False), beating(True),
         configured("heartbeat_timeout_s"),
         lambda h, k: h.notes.get("lost_at"), setup=heartbeats(via_bus=True), window=45),
    Case("estop", "estop:fault_test", Reaction.DAMP, lambda h, r: h.loop.safety.estop("fault_test", h.loop.ticks),
         nothing, zero),
    Case("estop_bus", "estop:operator", Reaction.DAMP, lambda h, r: h.notes["bus"].receive("estop", b'{"reason": "fault test"}'),
         nothing, zero, setup=operator_link),
    Case("tick_exception", "tick_exception:RuntimeError", Reaction.DAMP, raising_driver, clear_state, zero),
    # malformed input: the value is its size (the quaternion: its norm), the threshold the expected one
    Case("short_state_q", "malformed_state_q", Reaction.DAMP, resized_state("q", -3), clear_state,
         lambda h: len(h.driver.joint_names)),
    Case("long_state_dq", "malformed_state_dq", Reaction.DAMP, resized_state("dq", 3), clear_state,
         lambda h: len(h.driver.joint_names)),
    Case("short_imu_quat", "malformed_imu_quat", Reaction.DAMP, resized_state("quat", -1), clear_state, lambda h: 4),
    Case("zero_imu_quat", "malformed_imu_quat_norm", Reaction.DAMP, scaled_quat(0.0), clear_state, lambda h: 1.0),
    Case("scaled_imu_quat", "malformed_imu_quat_norm", Reaction.DAMP, scaled_quat(50.0), clear_state, lambda h: 1.0),
    Case("wide_action", "malformed_action", Reaction.DAMP, resized_action(4),
         lambda h: setattr(h.policy, "action_fault", None), lambda h: h.policy.contract.n_actions, policy_path=True),
    Case("empty_action", "malformed_action", Reaction.DAMP,
         lambda h, r: resized_action(-h.policy.contract.n_actions)(h, r),
         lambda h: setattr(h.policy, "action_fault", None), lambda h: h.policy.contract.n_actions, policy_path=True),
    Case("nan_heights_age", "perception_stale", Reaction.STOP, heights_fault(age_s=NAN),
         lambda h: h.heights.clear(), configured("perception_max_age_s"), perceptive=True),
    Case("nan_heights_valid", "perception_invalid", Reaction.STOP, heights_fault(valid_fraction=NAN),
         lambda h: h.heights.clear(), configured("perception_min_valid"), perceptive=True),
    Case("nan_odometry_jump", "odometry_jump", Reaction.STOP, heights_fault(pose_jump_m=NAN),
         lambda h: h.heights.clear(), configured("odometry_jump_m"), perceptive=True),
    Case("short_heights", "malformed_heights", Reaction.STOP, heights_fault(z=np.zeros(90)),
         lambda h: h.heights.clear(), lambda h: h.policy.contract.n_heights, perceptive=True),
]
CASE_IDS = [c.name for c in CASES]


# --- the run ---------------------------------------------------------------------
def run_case(case: Case, phase: Mode, seed: int, robot, standing, policies) -> tuple[Harness, int, int | None]:
    """Inject `case` at a random tick; returns (harness, condition tick, walk request tick)."""
    rng = np.random.default_rng(seed)
    h = Harness(robot, standing, policies[case.perceptive], phase, seed=seed)
    if case.setup is not None:
        case.setup(h)
    k = int(rng.integers(5, 30))
    h.at(k, lambda h: case.inject(h, rng))
    walk_at = None
    ticks = k + case.window
    if case.policy_path and phase == Mode.HOLD:  # the fault waits in the policy path until walking starts
        walk_at = k + int(rng.integers(2, 10))
        h.at(walk_at, lambda h: h.loop.request("walk"))
        ticks = walk_at + case.window

    def clear_once_latched(h: Harness) -> None:  # the fault goes away; the latch must stay
        if h.loop.safety.latched is not None and "cleared_at" not in h.notes:
            h.notes["cleared_at"] = h.next_tick + 2
            h.at(h.next_tick + 2, case.clear)

    h.every_tick.append(clear_once_latched)
    h.run(ticks)
    cond = case.condition(h, k)
    if walk_at is not None and cond is not None:
        cond = max(cond, walk_at)
    return h, cond, walk_at


@pytest.fixture
def policies(stand_policy, perceptive_policy):
    return {False: stand_policy, True: perceptive_policy}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("phase", [Mode.HOLD, Mode.WALK], ids=["hold", "walk"])
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_fault_reaction_latency_latch_and_log(case, phase, seed, robot, standing, policies, caplog):
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h, cond, walk_at = run_case(case, phase, seed, robot, standing, policies)
    loop, safety = h.loop, h.loop.safety
    monitor = h.notes.get("monitor", case.monitor)
    assert cond is not None, f"{case.name}: the fault condition never held"
    if walk_at is not None:  # standing: the fault had no effect until walking started
        assert all(r.mode == Mode.HOLD and r.kp.all() for r in h.records[:walk_at]) and not any(
            t.tick < walk_at for t in safety.trips)

    # the cause: first trip, in the condition's tick, logged with value and threshold
    assert len(h.records) == h.ticks_run  # loop.run completed every tick
    assert safety.trips, f"{case.name}: no trip"
    trip = safety.trips[0]
    assert trip.monitor == monitor and trip.reaction == case.reaction and trip.tick == cond, (trip, cond)
    line = f"safety trip '{monitor}': value {fmt(trip.value)} vs threshold {fmt(case.threshold(h))}"
    assert any(line in r.getMessage() and r.name == "pimd.safety" for r in caplog.records), line
    if case.name != "tick_exception":
        assert not any(t.monitor.startswith("tick_exception") for t in safety.trips), safety.trips
        assert not any("control tick failed" in r.getMessage() for r in caplog.records)

    # the reaction and its latency
    react = h.reaction_tick(cond, case.reaction)
    assert react is not None, f"{case.name}: no {case.reaction.name} output after tick {cond}"
    latency = react - cond
    print(f"latency {case.name} {phase.value} seed {seed}: {latency} ticks (condition tick {cond})")
    assert 0 <= latency <= MAX_LATENCY

    # latched from the reaction to the end, also after the fault was cleared
    assert h.notes["cleared_at"] < len(h.records) - 5, "the fault was not cleared long enough before the end"
    mode_at = Mode.WALK if walk_at is not None else phase
    for r in h.records[react:]:
        assert (r.kd > 0).all(), f"tick {r.tick}: limp"
        if case.reaction == Reaction.DAMP:
            assert r.mode == Mode.DAMP and not r.kp.any(), f"tick {r.tick}: {r.mode}"
        else:
            assert r.mode == mode_at and (r.kp > 0).all() and not r.velocity_seen.any(), f"tick {r.tick}: {r}"
    assert safety.latched is not None and safety.latched.reaction == case.reaction

    # stand/walk refused while latched; the operator's reset clears it
    assert not loop.request("stand") and not loop.request("walk")
    assert loop.modes.mode == h.records[-1].mode
    loop.request("reset")
    assert safety.latched is None
    if case.reaction == Reaction.DAMP:
        assert loop.modes.mode == Mode.PASSIVE and loop.request("stand")
    else:
        h.run(3)
        r = h.records[-1]
        assert r.mode == mode_at and np.allclose(r.velocity_seen, h.velocity) and safety.latched is None


@pytest.mark.parametrize("phase", [Mode.HOLD, Mode.WALK], ids=["hold", "walk"])
def test_warn_only_driver_fault_is_logged_and_control_kept(phase, robot, standing, stand_policy, caplog):
    h = Harness(robot, standing, stand_policy, phase, seed=3)
    crc = Fault("inj:lowstate", "crc", 7.0, "bad checksum")
    h.at(10, lambda h: setattr(h.driver, "fault_every_tick", crc))
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(70)
    assert h.loop.safety.trips == [] and h.loop.safety.latched is None
    assert all(r.mode == phase and (r.kp > 0).all() and (r.kd > 0).all() for r in h.records)
    warned = [r.getMessage() for r in caplog.records if "inj:lowstate/crc" in r.getMessage()]
    assert len(warned) == 2 and "value 7 at tick 10" in warned[0] and "(49 more since tick 10)" in warned[1]


OVERRIDES = [("overrun_streak", "warn"), ("overrun_window", "warn"), ("perception_stale", "damp"),
             ("heartbeat_lost", "damp")]


@pytest.mark.parametrize("name,reaction", OVERRIDES)
def test_reaction_is_configurable(name, reaction, robot, standing, policies, caplog):
    case = next(c for c in CASES if c.name == name)
    reactions = {case.name: reaction}
    if name == "overrun_streak":  # every tick late fills the window too
        reactions["overrun_window"] = reaction
    robot = dataclasses.replace(robot, safety=dataclasses.replace(robot.safety, reactions=reactions))
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h, cond, _ = run_case(case, Mode.WALK, 1, robot, standing, policies)
    monitor = h.notes.get("monitor", case.monitor)
    logged = [r for r in caplog.records if r.getMessage().startswith(f"safety trip '{monitor}'")]
    if reaction == "warn":
        assert h.loop.safety.trips == [] and h.loop.safety.latched is None
        assert all(r.mode == Mode.WALK and (r.kp > 0).all() for r in h.records)
        assert logged and logged[0].levelno == logging.WARNING and "-> warn" in logged[0].getMessage()
    else:
        trip = h.loop.safety.trips[0]
        assert trip.monitor == monitor and trip.reaction == Reaction.DAMP
        react = h.reaction_tick(cond, Reaction.DAMP)
        assert react is not None and react - cond <= MAX_LATENCY
        assert logged and "-> damp" in logged[0].getMessage()


@pytest.mark.parametrize("phase", [Mode.HOLD, Mode.WALK], ids=["hold", "walk"])
def test_an_odometry_that_tells_the_truth_does_not_trip_the_velocity_check(phase, robot, standing, perceptive_policy):
    """The control for 'odometry_velocity': the emulator's true base velocity as the odometry's, the
    robot shoved (a real velocity for the stance foot to measure): the stance foot's estimate follows
    it closely, in both directions, and nothing trips."""
    h = Harness(robot, standing, perceptive_policy, phase, seed=6)
    errors, speeds = [], []

    def true_velocity(h: Harness) -> None:
        v, yaw = h.emu.base_lin_vel_world, yaw_of(h.emu.base_quat)
        c, s = math.cos(yaw), math.sin(yaw)
        h.heights.velocity_xy = truth = (c * v[0] + s * v[1], c * v[1] - s * v[0])
        legs = h.loop.stance_velocity.xy
        errors.append(math.hypot(truth[0] - legs[0], truth[1] - legs[1]))
        speeds.append(math.hypot(*truth))

    h.every_tick.append(true_velocity)
    h.at(20, lambda h: h.emu.push((30.0, 20.0, 0.0), ticks=10))
    h.run(120)
    assert h.loop.safety.trips == [] and h.records[-1].mode == phase
    print(f"{phase.value}: true speed max {max(speeds):.3f} m/s, stance foot's error max {max(errors[2:]):.3f} m/s")
    assert max(speeds) > 0.05  # the shove moved it
    assert max(errors[2:]) < max(speeds)  # a sign error would be about twice the speed, a turned frame 1.4 times

"""End to end: simulated Mid-360 on the MuJoCo robot, KISS-ICP, the map and the 96 heights
against ground truth on stairs (lockstep); and the wire face (worker processes, UDP)."""
import logging
import math
import time

import numpy as np
import pytest

from pimd.contract import PolicyContract
from pimd.safety import Safety
from pimd.drivers.emulator import Emulator
from pimd.heights import GroundTruthHeights
from pimd.perception.mid360 import Mid360Config
from pimd.perception.mount import MountKinematics
from pimd.perception.pipeline import PerceptionPipeline, base_from_sensor
from pimd.perception.scripted_motion import ScriptedRobot, WalkPath, hall
from pimd.perception.simulated_mid360 import EmulatorPorts, Mid360Emulator, SimulatedMid360, SimulatedMid360Config
from pimd.robot_config import load_robot_config
from pimd.terrain import START, make_terrain

DT = 0.02


@pytest.fixture(scope="module")
def h1():
    return load_robot_config("h1")


def test_sensor_extrinsic_looks_down_from_the_torso(h1):
    t = base_from_sensor(h1)
    assert 0.6 < t[2, 3] < 0.75  # the Mid-360 sits ~0.68 m above the pelvis
    np.testing.assert_allclose(t[:3, 2], [0, 0, -1], atol=1e-6)  # upside down: sensor z points down


def test_heights_on_stairs_match_ground_truth(h1):
    grid = PolicyContract.for_robot(h1, "pim").heights
    terrain = hall(make_terrain("stairs_up"))  # 15 cm risers from x = START
    emu = Emulator(h1, terrain)  # the emulator's world; the robot is moved along the path kinematically
    # from 2 m before the stairs: the ground under the robot is seen >= 1.3 m ahead (blind zone)
    bot = ScriptedRobot(h1, terrain, WalkPath(speed=0.6, stand_s=0.8, start_x=START - 2.0, goal_x=START + 0.7),
                        model=emu.model)
    pipe = PerceptionPipeline.lockstep(h1, grid, bot, sensor_cfg=SimulatedMid360Config(seed=3))
    truth = GroundTruthHeights(terrain, grid, lambda: (bot.base_pos, bot.base_quat))
    errs, assumed = [], []
    for k in range(1, int(5.6 / DT)):
        bot.set_time(k * DT)
        pipe.set_joints(bot.joint_positions())  # the legs stand on the steps: the foot anchor uses them
        pipe.step()
        h = pipe.sample()
        if h.valid_fraction > 0:
            assumed.append(h.assumed_fraction)
        if bot.base_pos[0] > START - 0.05:  # 1.95 m walked: the ground under the robot has been in view
            g = truth.sample()
            errs.append((h.z - h.base_z) - (g.z - g.base_z))
            assert h.valid_fraction > 0.9 and h.age_s <= 0.12
    e = np.abs(np.concatenate(errs))
    st = pipe.stats()
    assert st["frames_mapped"] >= 45 and st["frames_dropped"] == 0
    # most samples within centimetres; a few near risers are off by a step where the odometry's
    # drift since the cells were seen (the blind zone: >= 1.3 m ahead) moved the edge
    assert np.sqrt(np.mean(e ** 2)) < 0.045 and np.percentile(e, 90) < 0.05 and np.median(e) < 0.02
    assert np.ptp(truth.sample().z) > 0.4  # the samples really span several steps
    # standing, every height is the start-up footprint prior (the LiDAR cannot see there); walked off it, none
    assert assumed[0] == 1.0 and assumed[-1] == 0.0 and pipe.stats()["assumed_fraction"] == 0.0


def height_trip(robot, h) -> str | None:
    """The safety monitor these heights trip, if any (the daemon's own check)."""
    safety = Safety(robot)
    safety.check_heights(h.age_s, h.valid_fraction, h.pose_jump_m, 0)
    return None if safety.latched is None else safety.latched.monitor


def test_before_gravity_alignment_heights_are_invalid(h1):
    grid = PolicyContract.for_robot(h1, "pim").heights
    bot = ScriptedRobot(h1, make_terrain("flat"), WalkPath(stand_s=10.0))
    pipe = PerceptionPipeline.lockstep(h1, grid, bot)
    for k in range(1, 10):  # 0.18 s: fewer accelerometer samples than the alignment needs
        bot.set_time(k * DT)
        pipe.step()
    h = pipe.sample()
    assert h.valid_fraction == 0.0 and math.isinf(h.age_s)
    assert height_trip(h1, h) == "perception_stale"


def test_wire_pipeline_streams_and_reports_a_stopped_sensor(h1):
    grid = PolicyContract.for_robot(h1, "pim").heights
    terrain = hall(make_terrain("flat"))
    bot = ScriptedRobot(h1, terrain, WalkPath(stand_s=100.0))
    sensor = Mid360Emulator(EmulatorPorts("127.0.0.1", 0, 0, 0, 0))
    ports = sensor.bound_ports
    driver_cfg = Mid360Config(discovery_addr=("127.0.0.1", ports.discovery), host_cmd_port=0, host_point_port=0,
                              host_imu_port=0)
    sim = SimulatedMid360(bot.model, bot.data, h1.lidar, SimulatedMid360Config(seed=4), t0_ns=time.monotonic_ns())
    pipe = PerceptionPipeline.wire(h1, grid, driver_cfg=driver_cfg)
    q = bot.joint_positions()  # the legs bent so that the soles stand on the floor
    try:
        deadline = time.monotonic() + 30.0
        good = None
        while time.monotonic() < deadline:
            pipe.set_joints(q)  # as the daemon does each tick: the worker takes the mount's pose from them
            sensor.poll_control()
            sensor.send(sim.advance(time.monotonic_ns()))
            time.sleep(0.01)
            h = pipe.sample()
            if h.age_s < 0.3 and pipe.stats().get("frames_mapped", 0) >= 10:
                good = h
                break
        assert good is not None, pipe.stats()
        # standing still, the sensor has never seen the ground within 1.3 m: the footprint prior
        # (the ground the feet stand on) covers it
        assert good.valid_fraction > 0.8 and height_trip(h1, good) is None
        g = GroundTruthHeights(terrain, grid, lambda: (bot.base_pos, bot.base_quat)).sample()
        e = (good.z - good.base_z) - (g.z - g.base_z)
        # flat floor under the robot, never seen (blind zone): the prior, at the soles' height
        assert np.sqrt(np.mean(e ** 2)) < 0.04 and np.abs(e).max() < 0.1
        st = pipe.stats()
        assert st["connected"] and st["driver"]["point_packets"] > 0 and st["frames_mapped"] >= 10
        assert st["joint_updates"] > 0 and st["bad_joints"] == 0
        time.sleep(0.8)  # the sensor stops: heights age, safety is told
        h = pipe.sample()
        assert h.age_s > 0.5 and height_trip(h1, h) == "perception_stale"
        assert pipe.stats()["sensor_stale"]
    finally:
        pipe.close()
        sensor.close()
    assert not pipe.stats().get("worker_alive", False)


def test_lockstep_face_on_the_physics_emulator(h1):
    """As the daemon would use it: the clock's advance steps physics, then perception."""
    grid = PolicyContract.for_robot(h1, "pim").heights
    emu = Emulator(h1, hall(make_terrain("flat")))  # hanging on the hoist, limp
    pipe = PerceptionPipeline.lockstep(h1, grid, emu)
    for _ in range(75):  # 1.5 s: gravity is aligned once the limp swing on the hoist has calmed
        emu.step_tick()
        pipe.step()
    h = pipe.sample()
    assert h.age_s < 0.15 and np.isfinite(h.z).all()
    rel = h.z - h.base_z
    truth = emu.terrain.height(0.0, 0.0) - emu.base_pos[2]
    assert abs(np.median(rel) - truth) < 0.05  # the floor about a metre below the pelvis
    assert pipe.stats()["frames_mapped"] >= 5


def test_empty_and_nan_frames_are_counted_not_fatal(h1):
    from pimd.perception.frames import ImuSample, LidarFrame
    from pimd.perception.odometry import InlineOdometry
    from pimd.perception.pipeline import PerceptionConfig, PerceptionCore

    cfg = PerceptionConfig()
    core = PerceptionCore(cfg, MountKinematics(h1), InlineOdometry(cfg.odometry))
    nan_frame = LidarFrame(np.full((3000, 3), np.nan), np.arange(3000, dtype=np.int64), 0, 100_000_000, seq=0)
    core.on_frame(nan_frame, 0.0)  # before gravity alignment: skipped, counted
    for k in range(cfg.odometry.gravity_samples):
        core.on_imu(ImuSample(k * 5_000_000, np.zeros(3), np.array([0.0, 0.0, -1.0])))
    core.on_frame(LidarFrame(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), 0, 100_000_000, seq=1), 0.0)
    core.on_frame(nan_frame, 0.0)
    assert not core.poll()
    c = core.counts
    assert c["frames"] == 3 and c["frames_before_gravity"] == 1 and c["frames_empty"] == 2
    assert c["nonfinite_points"] == 3000 and c["frames_mapped"] == 0


def test_a_dead_perception_worker_is_named_once(h1, caplog):
    """Killed (OOM, a crash in KISS-ICP's process tree): the heights go stale, which safety acts on;
    the log says why, once."""
    import os
    import signal

    from pimd.perception.pipeline import WORKER_CHECK_SAMPLES

    grid = PolicyContract.for_robot(h1, "pim").heights
    sensor = Mid360Emulator(EmulatorPorts("127.0.0.1", 0, 0, 0, 0))
    driver_cfg = Mid360Config(discovery_addr=("127.0.0.1", sensor.bound_ports.discovery), host_cmd_port=0,
                              host_point_port=0, host_imu_port=0)
    pipe = PerceptionPipeline.wire(h1, grid, driver_cfg=driver_cfg)
    try:
        pid = pipe._proc.pid
        os.kill(pid, signal.SIGKILL)
        pipe._proc.join(timeout=10.0)
        with caplog.at_level(logging.ERROR, logger="pimd.perception"):
            for _ in range(3 * WORKER_CHECK_SAMPLES):
                h = pipe.sample()
        named = [r.getMessage() for r in caplog.records if "perception worker" in r.getMessage()]
        assert named == [f"perception worker (pid {pid}) exited with code -9: no new terrain heights"]
        assert height_trip(h1, h) is not None  # no map ever came: not usable
    finally:
        pipe.close()
        sensor.close()

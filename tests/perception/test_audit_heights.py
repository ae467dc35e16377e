"""Audit references for the height pipeline: hand-built maps and poses, expectations computed
here, not by the code under test."""
import multiprocessing as mp

import numpy as np
import pytest

from pimd.contract import HeightGrid
from pimd.perception.pipeline import PerceptionConfig, PerceptionPipeline
from pimd.perception.sampler import FillConfig, raster_capacity, rasterize
from pimd.perception.snapshot import MapSnapshot, SharedSnapshot
from pimd.robot_config import load_robot_config
from pimd.safety import Safety

GRID = HeightGrid(nx=12, ny=8, length_x=1.2, length_y=0.8, offset=-1.0, scale=1.0, clip=1.0)
N, RES = 100, 0.04


def flat_snapshot(t: float) -> MapSnapshot:
    s = MapSnapshot(np.zeros((N, N), dtype=np.float32), np.ones((N, N), dtype=bool), np.array([-2.0, -2.0]), RES,
                    t, t, np.eye(3), np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 1)
    s.raster = rasterize(s, FillConfig(), (slice(20, 80), slice(20, 80)))
    return s


def _exit() -> None:
    pass


def test_heights_age_when_the_worker_died_in_the_middle_of_a_write():
    """A worker killed (OOM, SIGKILL on close) while it wrote leaves the seqlock odd for good:
    every read is torn. The loop then gets the previous heights, which must keep ageing so that
    safety sees them go stale; they read 0 s old for ever before."""
    shared = SharedSnapshot(N, raster_capacity(N, FillConfig(), RES), create=True)
    dead = mp.get_context("fork").Process(target=_exit)
    dead.start()
    dead.join()
    clock = [1.0]
    pipe = PerceptionPipeline(GRID, PerceptionConfig(), lambda: clock[0])
    pipe._shared, pipe._proc = shared, dead
    try:
        shared.write_map(flat_snapshot(1.0))
        assert pipe.sample().age_s == 0.0
        shared._begin()  # the write the worker never finished
        for k in range(1, 51):
            clock[0] = 1.0 + 0.02 * k
            h = pipe.sample()
        assert h.age_s == pytest.approx(1.0)
        safety = Safety(load_robot_config("h1"))
        safety.check_heights(h.age_s, h.valid_fraction, h.pose_jump_m, 0)
        assert safety.latched is not None and safety.latched.monitor == "perception_stale"
    finally:
        pipe._shared = None
        shared.close(unlink=True)



@pytest.mark.parametrize("reads_g", [0.97, 1.03])
def test_gravity_aligns_on_an_accelerometer_a_few_percent_off_1_g(reads_g):
    """At rest a MEMS accelerometer reads 1 g give or take its zero-g offset and scale error
    (tens of mg, and more with temperature); FAST-LIO rescales by the mean's norm for that.
    Calm is steadiness, not exactly 1 g: a unit reading 1.03 g at rest never aligned, so the map
    never started."""
    from pimd.perception.frames import ImuSample
    from pimd.perception.odometry import GravityAligner

    rng = np.random.default_rng(0)
    al = GravityAligner(100)
    for k in range(150):
        al.add(ImuSample(k * 5_000_000, rng.normal(0, 0.003, 3), np.array([0.0, 0.0, -reads_g]) + rng.normal(0, 0.002, 3)))
    assert al.done
    np.testing.assert_allclose(al.mean_acc, [0.0, 0.0, -reads_g], atol=0.002)


def test_a_steady_but_noisy_accelerometer_aligns():
    """Readings alternating 1.015 g / 0.99 g (noise, every one within 0.0125 g of the window's mean)
    are steady. The run was judged against a mean that started at its first sample: 0.99 was
    0.025 g from it, so every run restarted and gravity never aligned."""
    from pimd.perception.frames import ImuSample
    from pimd.perception.odometry import GravityAligner

    al = GravityAligner(100)
    for k in range(300):
        al.add(ImuSample(k * 5_000_000, np.zeros(3), np.array([0.0, 0.0, -(1.015 if k % 2 == 0 else 0.99)])))
    assert al.done
    np.testing.assert_allclose(al.mean_acc, [0.0, 0.0, -1.0025], atol=1e-3)


def test_a_swinging_accelerometer_is_still_not_calm():
    """A sensor swinging slowly (rate under the limit) whose specific force rises and falls by
    5 % around 1.03 g is not averaged."""
    from pimd.perception.frames import ImuSample
    from pimd.perception.odometry import GravityAligner

    al = GravityAligner(100)
    for k in range(400):
        g = 1.03 + 0.05 * np.sin(2 * np.pi * k * 0.005)
        al.add(ImuSample(k * 5_000_000, np.array([0.0, 0.3, 0.0]), np.array([0.0, 0.0, -g])))
    assert not al.done


def test_the_base_velocity_is_the_base_s_not_the_sensor_s():
    """A robot turning on the spot at 1 rad/s with its sensor 0.3 m ahead of the base: the base
    stands, the sensor runs a circle at 0.3 m/s. The estimate's v_m (the sampler moves the base
    on by it to the tick) was the sensor's velocity."""
    from pimd.perception.frames import ImuSample
    from pimd.perception.geometry import inv_pose, pose, rot_rpy
    from pimd.perception.odometry import PoseTracker, PositionFilter

    t_bs = pose(np.eye(3), np.array([0.3, 0.0, 0.68]))
    tr = PoseTracker(t_bs, 100, position=PositionFilter(), rotation_gain=0.05)
    w, t_turn = 1.0, 1.0
    s0 = None
    for k in range(600):  # 3 s at 200 Hz: 1 s standing (alignment), then turning
        t = k * 0.005
        yaw = w * max(0.0, t - t_turn)
        rate = w if t > t_turn else 0.0
        t_ms = pose(rot_rpy(0, 0, yaw), np.zeros(3)) @ t_bs
        acc_m = -rate ** 2 * (t_ms[:3, 3] * np.array([1.0, 1.0, 0.0]))  # centripetal
        f_s = t_ms[:3, :3].T @ (acc_m / 9.80665 + np.array([0.0, 0.0, 1.0]))
        tr.on_imu(ImuSample(k * 5_000_000, np.array([0.0, 0.0, rate]), f_s))
        if k % 20 == 0 and tr.aligner.done:
            s0 = t_ms if s0 is None else s0
            tr.on_lidar(k * 5_000_000, inv_pose(s0) @ t_ms)
    est = tr.estimate()
    sensor_v = np.linalg.norm(tr.position.v)
    assert sensor_v > 0.25  # the sensor does run
    assert np.linalg.norm(est.v_m) < 0.05, est.v_m


def test_a_map_moved_past_its_extent_forgets_where_its_faces_were():
    """A move of more than the map's width (an odometry jump, a long dropout) clears every cell;
    the face layers' x/y sums stayed, so a riser seen next in a cell that had held one got an
    edge line pulled toward the old riser's coordinates."""
    from pimd.perception.elevation_map import ElevationMap

    rng = np.random.default_rng(0)

    def step_frame(x0):  # a 0.3 m step up at x = x0 + 1 and its riser
        x, y = rng.uniform(x0 + 0.4, x0 + 1.8, 20000), rng.uniform(-0.8, 0.8, 20000)
        tread = np.stack([x, y, np.where(x < x0 + 1.0, 0.0, 0.3)], axis=1)
        riser = np.stack([x0 + 1.0 + rng.normal(0, 0.01, 5000), rng.uniform(-0.8, 0.8, 5000),
                          rng.uniform(0, 0.3, 5000)], axis=1)
        return np.vstack([tread, riser])

    m = ElevationMap()
    for k in range(5):
        m.update(step_frame(0.0), np.array([0.0, 0.0, 1.7]), 0.1 * k)
    m.move_to(np.array([10.0, 0.0]))  # 250 cells: the same cells now hold x + 10 m
    m.update(step_frame(10.0), np.array([10.0, 0.0, 1.7]), 0.5)
    m.update(step_frame(10.0), np.array([10.0, 0.0, 1.7]), 0.6)
    face, fx, _ = m.faces()
    assert face.sum() > 20
    np.testing.assert_allclose(fx[face], 11.0, atol=0.03)


class ScriptedOdometry:
    """KISS-ICP's answers set by the test: each submitted frame registers at `pose`."""

    def __init__(self):
        self.pose = np.eye(4)
        self._done = []
        self.dropped = self.failed = 0

    def submit(self, seq, points):
        self._done.append((seq, self.pose.copy(), 0.0))
        return True

    def poll(self):
        out, self._done = self._done, []
        return out


def test_an_odometry_jump_shows_whole_in_the_stats():
    """KISS-ICP's position jumping 0.5 m while the IMU says the robot stands (a failed
    registration, a relocalisation): the position filter takes it in over a second, so the
    heights' pose_jump_m peaks near 9 cm (safety's odometry_jump is 0.25 m). The stats show the
    LiDAR position's disagreement with the IMU's prediction whole."""
    from pimd.perception.frames import ImuSample, LidarFrame
    from pimd.perception.mount import MountKinematics
    from pimd.perception.pipeline import PerceptionCore

    h1 = load_robot_config("h1")
    odo = ScriptedOdometry()
    core = PerceptionCore(PerceptionConfig(standing_height_m=1.0), MountKinematics(h1), odo)
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-3, 3, (2000, 2)), np.full(2000, 1.68)])  # upside down: ground at +z
    seq = 0
    for k in range(1, 1200):  # 6 s at 200 Hz, a frame every 0.1 s, heights at 50 Hz
        t_ns = k * 5_000_000
        core.on_imu(ImuSample(t_ns, np.zeros(3), np.array([0.0, 0.0, -1.0])))
        if k % 20 == 0:
            if t_ns == 3_000_000_000:
                assert core.stats()["odometry_innovation_max_m"] < 0.01
                odo.pose = np.eye(4)
                odo.pose[0, 3] = 0.5
            core.on_frame(LidarFrame(ground, np.full(2000, t_ns), t_ns - 100_000_000, t_ns, seq), 0.0)
            seq += 1
        core.poll()
    assert core.stats()["odometry_innovation_max_m"] == pytest.approx(0.5, abs=0.02)


def test_a_torn_read_is_not_the_next_pose_jump_s_reference():
    """The loop read the pose while the worker wrote it (the first map: pose_t set, position
    still zero); the read is torn and redone, but the sampler kept the torn position as its
    reference, so the good read right after it showed a jump of the base height, ~1 m:
    odometry_jump at start-up."""
    from pimd.perception import snapshot as snap

    shared = SharedSnapshot(N, raster_capacity(N, FillConfig(), RES), create=True)
    dead = mp.get_context("fork").Process(target=_exit)
    dead.start()
    dead.join()
    pipe = PerceptionPipeline(GRID, PerceptionConfig(), lambda: 1.0)
    pipe._shared, pipe._proc = shared, dead
    try:
        shared.write_map(flat_snapshot(1.0))  # base at (0, 0, 1)
        shared._begin()  # the worker is writing: the position half written
        shared.header[snap._P] = 0.0
        real = shared.consistent
        calls = []

        def consistent(seq):  # the writer finishes while the loop samples its first try
            if not calls:
                shared.header[snap._P] = (0.0, 0.0, 1.0)
                shared._end()
            calls.append(seq)
            return real(seq)

        shared.consistent = consistent
        h = pipe.sample()
        assert len(calls) == 2 and h.base_z == 1.0
        assert h.pose_jump_m == 0.0
    finally:
        pipe._shared = None
        del shared.consistent
        shared.close(unlink=True)

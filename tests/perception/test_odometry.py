"""Gravity alignment, IMU propagation, deskewing and KISS-ICP in-process and in its own process."""
import math

import numpy as np
import pytest

from pimd.perception.frames import ImuSample
from pimd.perception.geometry import gravity_frame, pose, rot_rpy, yaw_of_rot
from pimd.perception.odometry import (InlineOdometry, OdometryConfig, OdometryProcess, PoseTracker, PositionFilter,
                                     deskew)


def test_gravity_frame_of_an_upside_down_sensor_keeps_the_heading():
    r_ws = rot_rpy(math.pi, 0.05, 0.3)  # mounted upside down, slightly pitched, yawed
    up_in_sensor = r_ws.T @ np.array([0.0, 0.0, 1.0])
    r = gravity_frame(up_in_sensor)
    np.testing.assert_allclose(r @ up_in_sensor, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    # the map differs from the world by a yaw only: the heading of sensor x is kept
    m_from_w = r @ r_ws.T
    np.testing.assert_allclose(m_from_w[2], [0, 0, 1], atol=1e-12)
    assert abs(yaw_of_rot(r @ np.eye(3)) - 0.0) < 1e-12  # sensor x maps onto the map's x-z plane


def imu(t_ns, gyro=(0.0, 0.0, 0.0), acc=(0.0, 0.0, -1.0)):
    return ImuSample(t_ns, np.array(gyro, dtype=float), np.array(acc, dtype=float))


def test_pose_tracker_aligns_and_propagates_with_the_gyro():
    tr = PoseTracker(np.eye(4), gravity_samples=10)
    for k in range(10):  # at rest, upside down: acc (0, 0, -1) g, a gyro bias of 0.01 rad/s about z
        tr.on_imu(imu(k * 5_000_000, gyro=(0, 0, 0.01)))
    assert tr.aligner.done and tr.estimate() is None
    np.testing.assert_allclose(tr.aligner.gyro_bias, [0, 0, 0.01])
    tr.on_lidar(50_000_000, np.eye(4))
    e = tr.estimate()
    np.testing.assert_allclose(e.r_mb @ np.array([0, 0, -1.0]), [0, 0, 1], atol=1e-9)  # sensor -z is up
    for k in range(1, 21):  # 0.1 s turning at 1 rad/s about sensor z (map -z: upside down)
        tr.on_imu(imu(50_000_000 + k * 5_000_000, gyro=(0, 0, 1.01)))
    e = tr.estimate()
    assert e.t_ns == 150_000_000
    assert abs(yaw_of_rot(e.r_mb) - (-0.1)) < 1e-6
    tr.on_lidar(100_000_000, pose(np.eye(3), np.array([0.05, 0.0, 0.0])))  # a late LiDAR pose re-anchors
    e = tr.estimate()
    assert abs(yaw_of_rot(e.r_mb) - (-0.05)) < 1e-6  # gyro after t = 0.1 s only
    assert 0.0 < tr.lidar[1][0, 3] < 0.05 and e.v_m[0] > 0  # the position filter moves toward the jump


def test_position_filter_follows_late_lidar_positions_with_the_imu():
    f = PositionFilter(meas_std=(0.03, 0.03, 0.03), acc_std=0.5)
    rng = np.random.default_rng(0)
    f.correct(0, np.zeros(3))
    errs = []
    for k in range(1, 401):  # 2 s at 200 Hz, constant 0.5 m/s along x: the accelerometer reads 0
        t = k * 5_000_000
        f.predict(t, np.zeros(3))
        if k % 20 == 0:  # a LiDAR position every 0.1 s, 2 cm noisy, arriving 40 ms late
            t_meas = t - 40_000_000
            f.correct(t_meas, np.array([0.5 * t_meas * 1e-9, 0, 0]) + rng.normal(0, 0.02, 3))
            errs.append(f.p[0] - 0.5 * t * 1e-9)
    assert abs(f.v[0] - 0.5) < 0.05 and f.t == 400 * 5_000_000
    assert np.sqrt(np.mean(np.square(errs[5:]))) < 0.012  # smoother than the 2 cm measurements


def test_deskew_moves_points_to_the_frame_end():
    pts = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    t = np.array([0, 100_000_000])
    out = deskew(pts, t, 100_000_000, np.zeros((2, 3)), np.array([1.0, 0.0, 0.0]))
    # moving +x at 1 m/s: a point seen 0.1 s before the end is 0.1 m closer in the end frame
    np.testing.assert_allclose(out, [[0.9, 0, 0], [1.0, 0, 0]])
    # turning +z by 0.01 rad since the first point: it is seen 0.01 rad further clockwise
    out = deskew(pts, t, 100_000_000, np.array([[0, 0, 0.01], [0, 0, 0]]), np.zeros(3))
    np.testing.assert_allclose(out[0], [1.0, -0.01, 0.0])


def test_gyro_rotation_between_a_point_and_the_frame_end():
    tr = PoseTracker(np.eye(4), gravity_samples=1)
    for k in range(21):  # 1 rad/s about z from t = 0 to 0.1 s
        tr.on_imu(imu(k * 5_000_000, gyro=(0, 0, 1.0) if k else (0, 0, 0)))
    th = tr.rotation_to(np.array([0, 50_000_000, 100_000_000]), 100_000_000)
    np.testing.assert_allclose(th[:, 2], [0.1, 0.05, 0.0], atol=1e-9)


def room(shift=np.zeros(3), n=6000, seed=0):
    """Points on the floor, walls and a few boxes of a 10 x 6 m room, seen from `shift`."""
    rng = np.random.default_rng(seed)
    k = n // 6
    floor = np.c_[rng.uniform(-5, 5, k), rng.uniform(-3, 3, k), np.zeros(k)]
    walls = np.vstack([np.c_[np.full(k, 5.0), rng.uniform(-3, 3, k), rng.uniform(0, 2.5, k)],
                       np.c_[np.full(k, -5.0), rng.uniform(-3, 3, k), rng.uniform(0, 2.5, k)],
                       np.c_[rng.uniform(-5, 5, k), np.full(k, 3.0), rng.uniform(0, 2.5, k)],
                       np.c_[rng.uniform(-5, 5, k), np.full(k, -3.0), rng.uniform(0, 2.5, k)]])
    box = np.c_[np.full(k, 1.5), rng.uniform(-0.5, 0.5, k), rng.uniform(0, 0.6, k)]
    return np.vstack([floor, walls, box]) - shift


@pytest.mark.parametrize("backend", [InlineOdometry, OdometryProcess])
def test_kiss_icp_follows_a_translation(backend):
    odo = backend(OdometryConfig(voxel_size=0.3, max_points_per_voxel=10))
    try:
        poses = {}
        for k in range(4):
            assert odo.submit(k, room(np.array([0.05 * k, 0.0, 0.0]), seed=k))
            deadline = 200
            while k not in poses and deadline:
                for seq, t, took in odo.poll():
                    poses[seq] = t
                if k not in poses:
                    import time
                    time.sleep(0.05)
                    deadline -= 1
        np.testing.assert_allclose(poses[3][:3, 3], [0.15, 0.0, 0.0], atol=0.02)
    finally:
        odo.close()


def test_odometry_process_bounds_its_queue():
    odo = OdometryProcess(OdometryConfig(max_in_flight=1))
    try:
        assert odo.submit(0, room())
        assert not odo.submit(1, room())  # one in flight: the next frame is dropped, not queued
        assert odo.dropped == 1
    finally:
        odo.close()


def test_attitude_between_lidar_poses_follows_the_gyro_not_the_jitter():
    """A sensor rocking about x (gyro exact, 0.5 rad/s for 0.1 s, back the next 0.1 s); the
    LiDAR attitudes carry +-8 mrad of jitter: the filtered roll stays much closer to the truth."""
    rng = np.random.default_rng(1)
    errs = {}
    for gain in (1.0, 0.05):
        tr = PoseTracker(np.eye(4), gravity_samples=1, rotation_gain=gain)
        tr.on_imu(imu(0, acc=(0.0, 0.0, 1.0)))  # upright sensor
        roll, roll0, e = 0.0, None, []
        for k in range(1, 401):  # 2 s at 200 Hz
            rate = 0.5 if (k - 1) // 20 % 2 == 0 else -0.5
            roll += rate * 0.005
            tr.on_imu(imu(k * 5_000_000, gyro=(rate, 0.0, 0.0), acc=(0.0, 0.0, 1.0)))
            if k % 20 == 0:  # KISS-ICP's poses are relative to its first (the sensor frame then)
                roll0 = roll if roll0 is None else roll0
                jitter = rng.normal(0, 0.008) if k > 20 else 0.0
                tr.on_lidar(k * 5_000_000, pose(rot_rpy(roll - roll0 + jitter, 0.0, 0.0), np.zeros(3)))
                r = tr.lidar[1][:3, :3]
                e.append(math.atan2(r[2, 1], r[2, 2]) - roll)
        errs[gain] = np.sqrt(np.mean(np.square(e[3:])))
    assert errs[1.0] > 0.003 and errs[0.05] < errs[1.0] / 2, errs

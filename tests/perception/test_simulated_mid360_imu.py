"""The simulated Mid-360's IMU saturates at the ICM40609's full scale (±2000 deg/s, ±32 g), as the
sensor does: finite differences of a physics pose give hundreds of g on an impact, which the
Livox parser refuses as implausible (past 64 g), so the odometry lost the samples a real sensor
would have sent, clipped."""
import math

import mujoco
import numpy as np

from pimd.perception.livox import IMU_ACC_MAX_G, IMU_GYRO_MAX
from pimd.perception.scripted_motion import ScriptedRobot, WalkPath
from pimd.perception.simulated_mid360 import SimulatedMid360, SimulatedMid360Config
from pimd.robot_config import load_robot_config
from pimd.terrain import make_terrain


def test_an_impact_saturates_the_imu_at_its_full_scale():
    h1 = load_robot_config("h1")
    bot = ScriptedRobot(h1, make_terrain("flat"), WalkPath(stand_s=10.0))
    sim = SimulatedMid360(bot.model, bot.data, h1.lidar, SimulatedMid360Config(seed=1))
    samples, t = [], 0
    for k in range(4):  # a 5 cm jump and a half-turn within 5 ms: about 200 g and 600 rad/s
        t += 5_000_000
        if k == 2:
            bot.data.qpos[2] += 0.05
            bot.data.qpos[3:7] = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
            mujoco.mj_kinematics(bot.model, bot.data)
        samples += sim.advance(t).imu
    acc = np.array([s.acc for s in samples])
    gyro = np.array([s.gyro for s in samples])
    assert np.abs(acc).max() == 32.0 and np.abs(gyro).max() == math.radians(2000.0)
    assert np.abs(acc).max() <= IMU_ACC_MAX_G and np.abs(gyro).max() <= IMU_GYRO_MAX  # what the parser takes

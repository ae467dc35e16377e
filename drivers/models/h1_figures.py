"""Unitree H1's figures, transcribed from Unitree's own files (no package ships them).

Source: unitreerobotics/unitree_rl_gym (BSD-3-Clause), `resources/robots/h1/urdf/h1.urdf`
(SolidWorks export) for the links and joints, and `resources/robots/h1/h1.xml` (their MJCF) for
the joint dynamics. Read 2026-12-25. Names and figures as written there, left side only: the
file's right links are the exact mirror (y of the COM, ixy and iyz negated; roll and yaw ranges
mirrored; the shoulder's roll negated). That URDF makes the torso and arm joints fixed (their
legs-only training); the robot's are revolute, with the limits that file gives them.
tests/models/test_vendor_fidelity.py holds the generated H1 model to this table.
"""
from __future__ import annotations

LINKS = {  # link: mass kg, COM m, inertia about the COM (ixx, iyy, izz, ixy, ixz, iyz) kg*m^2
    "pelvis": (5.39, (-0.0002, 4e-05, -0.04522), (0.044582, 0.0082464, 0.049021, 8.7034e-05, -1.9893e-05, 4.021e-06)),
    "left_hip_yaw_link": (2.244, (-0.04923, 0.0001, 0.0072),
                          (0.0025731, 0.0030444, 0.0022883, 9.159e-06, -0.00051948, 1.949e-06)),
    "left_hip_roll_link": (2.232, (-0.0058, -0.00319, -9e-05),
                           (0.0020603, 0.0022482, 0.0024323, 3.2115e-05, 2.878e-06, -7.813e-06)),
    "left_hip_pitch_link": (4.152, (0.00746, -0.02346, -0.08193),
                            (0.082618, 0.081579, 0.0060081, -0.00066654, 0.0040725, 0.0072024)),
    "left_knee_link": (1.721, (-0.00136, -0.00512, -0.1384),
                       (0.012205, 0.012509, 0.0020629, -6.8431e-05, 0.0010862, 0.00022549)),
    "left_ankle_link": (0.552448, (0.048568, 0.0, -0.045609), (0.000156, 0.00362, 0.003551, 0.0, 0.000143, 0.0)),
    "torso_link": (17.789, (0.000489, 0.002797, 0.20484), (0.4873, 0.40963, 0.12785, -0.00053763, 0.0020276, -0.00074582)),
    "left_shoulder_pitch_link": (1.033, (0.005045, 0.053657, -0.015715),
                                 (0.0012985, 0.00087279, 0.00097338, -1.7333e-05, 8.683e-06, 3.9656e-05)),
    "left_shoulder_roll_link": (0.793, (0.000679, 0.00115, -0.094076),
                                (0.0015742, 0.0016973, 0.0010183, 2.298e-06, -7.2265e-05, -6.3691e-05)),
    "left_shoulder_yaw_link": (0.839, (0.01365, 0.002767, -0.16266),
                               (0.003664, 0.0040789, 0.00066383, -1.0671e-05, 0.00034733, 7.0213e-05)),
    "left_elbow_link": (0.669, (0.15908, -0.000144, -0.015776),
                        (0.00042388, 0.0060062, 0.0060023, -3.6086e-05, 0.00029293, 4.664e-06)),
}
# joint: parent, child, origin xyz m, origin roll rad, axis, (lower, upper, effort N*m, velocity rad/s)
JOINTS = (
    ("left_hip_yaw_joint", "pelvis", "left_hip_yaw_link", (0.0, 0.0875, -0.1742), 0.0, (0, 0, 1), (-0.43, 0.43, 200, 23)),
    ("left_hip_roll_joint", "left_hip_yaw_link", "left_hip_roll_link", (0.039468, 0.0, 0.0), 0.0, (1, 0, 0),
     (-0.43, 0.43, 200, 23)),
    ("left_hip_pitch_joint", "left_hip_roll_link", "left_hip_pitch_link", (0.0, 0.11536, 0.0), 0.0, (0, 1, 0),
     (-1.57, 1.57, 200, 23)),
    ("left_knee_joint", "left_hip_pitch_link", "left_knee_link", (0.0, 0.0, -0.4), 0.0, (0, 1, 0), (-0.26, 2.05, 300, 14)),
    ("left_ankle_joint", "left_knee_link", "left_ankle_link", (0.0, 0.0, -0.4), 0.0, (0, 1, 0), (-0.87, 0.52, 40, 9)),
    ("torso_joint", "pelvis", "torso_link", (0.0, 0.0, 0.0), 0.0, (0, 0, 1), (-2.35, 2.35, 200, 23)),
    ("left_shoulder_pitch_joint", "torso_link", "left_shoulder_pitch_link", (0.0055, 0.15535, 0.42999), 0.43633, (0, 1, 0),
     (-2.87, 2.87, 40, 9)),
    ("left_shoulder_roll_joint", "left_shoulder_pitch_link", "left_shoulder_roll_link", (-0.0055, 0.0565, -0.0165),
     -0.43633, (1, 0, 0), (-0.34, 3.11, 40, 9)),
    ("left_shoulder_yaw_joint", "left_shoulder_roll_link", "left_shoulder_yaw_link", (0.0, 0.0, -0.1343), 0.0, (0, 0, 1),
     (-1.3, 4.45, 18, 20)),
    ("left_elbow_joint", "left_shoulder_yaw_link", "left_elbow_link", (0.0185, 0.0, -0.198), 0.0, (0, 1, 0),
     (-1.25, 2.61, 18, 20)),
)
IMU = ("torso_link", (-0.04452, -0.01891, 0.27756))  # imu_joint: fixed, no inertial
# h1.xml's <default><joint>: the same on every joint
ARMATURE, DAMPING, FRICTIONLOSS = 0.01, 0.001, 0.1

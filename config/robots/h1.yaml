# Unitree H1 (unitree_go low-level interface). Figures: shared/facts/unitree-h1.md; limits (ranges, efforts,
# velocities) are Unitree's URDF's (unitree_rl_gym resources/robots/h1/urdf/h1.urdf, transcribed in
# pimd/drivers/models/h1_figures.py), equal to the model's joints (tests/models/test_vendor_fidelity.py).
# Joints are matched by name everywhere; hardware_joints is the LowCmd/LowState motor index order.
# default_pose puts the centre of mass ~6 cm ahead of the ankles (mid-foot) on the model built from Unitree's
# figures: with GRUtopia's -0.4/0.8/-0.4 it sits 1 cm behind them, near the heel, and a position-held stand tips
# backwards. stand.kp/kd are the gains that hold the emulated H1 standing without a policy (about 3-4x unitree_rl_gym's walking gains on hip pitch, knee
# and ankle), checked on that model: check them on the hoisted robot before lowering it.
robot: h1
model:
  file: h1.xml
  base_body: pelvis
  foot_bodies: [left_ankle_link, right_ankle_link]
nominal_base_height: 1.0
hardware_joints: [right_hip_roll_joint, right_hip_pitch_joint, right_knee_joint, left_hip_roll_joint, left_hip_pitch_joint,
  left_knee_joint, torso_joint, left_hip_yaw_joint, right_hip_yaw_joint, null, left_ankle_joint, right_ankle_joint,
  right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_joint, left_shoulder_pitch_joint,
  left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_joint]
limits:
  left_hip_yaw_joint: {lower: -0.43, upper: 0.43, velocity: 23.0, effort: 200.0}
  left_hip_roll_joint: {lower: -0.43, upper: 0.43, velocity: 23.0, effort: 200.0}
  left_hip_pitch_joint: {lower: -1.57, upper: 1.57, velocity: 23.0, effort: 200.0}
  left_knee_joint: {lower: -0.26, upper: 2.05, velocity: 14.0, effort: 300.0}
  left_ankle_joint: {lower: -0.87, upper: 0.52, velocity: 9.0, effort: 40.0}
  right_hip_yaw_joint: {lower: -0.43, upper: 0.43, velocity: 23.0, effort: 200.0}
  right_hip_roll_joint: {lower: -0.43, upper: 0.43, velocity: 23.0, effort: 200.0}
  right_hip_pitch_joint: {lower: -1.57, upper: 1.57, velocity: 23.0, effort: 200.0}
  right_knee_joint: {lower: -0.26, upper: 2.05, velocity: 14.0, effort: 300.0}
  right_ankle_joint: {lower: -0.87, upper: 0.52, velocity: 9.0, effort: 40.0}
  torso_joint: {lower: -2.35, upper: 2.35, velocity: 23.0, effort: 200.0}
  left_shoulder_pitch_joint: {lower: -2.87, upper: 2.87, velocity: 9.0, effort: 40.0}
  left_shoulder_roll_joint: {lower: -0.34, upper: 3.11, velocity: 9.0, effort: 40.0}
  left_shoulder_yaw_joint: {lower: -1.3, upper: 4.45, velocity: 20.0, effort: 18.0}
  left_elbow_joint: {lower: -1.25, upper: 2.61, velocity: 20.0, effort: 18.0}
  right_shoulder_pitch_joint: {lower: -2.87, upper: 2.87, velocity: 9.0, effort: 40.0}
  right_shoulder_roll_joint: {lower: -3.11, upper: 0.34, velocity: 9.0, effort: 40.0}
  right_shoulder_yaw_joint: {lower: -4.45, upper: 1.3, velocity: 20.0, effort: 18.0}
  right_elbow_joint: {lower: -1.25, upper: 2.61, velocity: 20.0, effort: 18.0}
default_pose: {left_hip_yaw_joint: 0.0, left_hip_roll_joint: 0.0, left_hip_pitch_joint: -0.3, left_knee_joint: 0.8,
  left_ankle_joint: -0.5, right_hip_yaw_joint: 0.0, right_hip_roll_joint: 0.0, right_hip_pitch_joint: -0.3, right_knee_joint: 0.8,
  right_ankle_joint: -0.5, torso_joint: 0.0, left_shoulder_pitch_joint: 0.0, left_shoulder_roll_joint: 0.0, left_shoulder_yaw_joint: 0.0,
  left_elbow_joint: 0.0, right_shoulder_pitch_joint: 0.0, right_shoulder_roll_joint: 0.0, right_shoulder_yaw_joint: 0.0,
  right_elbow_joint: 0.0}
policy:
  joints: [left_hip_yaw_joint, left_hip_roll_joint, left_hip_pitch_joint, left_knee_joint, left_ankle_joint, right_hip_yaw_joint,
    right_hip_roll_joint, right_hip_pitch_joint, right_knee_joint, right_ankle_joint, torso_joint, left_shoulder_pitch_joint,
    left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_joint, right_shoulder_pitch_joint, right_shoulder_roll_joint,
    right_shoulder_yaw_joint, right_elbow_joint]
  kp: {left_hip_yaw_joint: 150.0, left_hip_roll_joint: 150.0, left_hip_pitch_joint: 150.0, left_knee_joint: 200.0,
    left_ankle_joint: 40.0, right_hip_yaw_joint: 150.0, right_hip_roll_joint: 150.0, right_hip_pitch_joint: 150.0,
    right_knee_joint: 200.0, right_ankle_joint: 40.0, torso_joint: 300.0, left_shoulder_pitch_joint: 100.0, left_shoulder_roll_joint: 100.0,
    left_shoulder_yaw_joint: 50.0, left_elbow_joint: 50.0, right_shoulder_pitch_joint: 100.0, right_shoulder_roll_joint: 100.0,
    right_shoulder_yaw_joint: 50.0, right_elbow_joint: 50.0}
  kd: {left_hip_yaw_joint: 2.0, left_hip_roll_joint: 2.0, left_hip_pitch_joint: 2.0, left_knee_joint: 4.0, left_ankle_joint: 2.0,
    right_hip_yaw_joint: 2.0, right_hip_roll_joint: 2.0, right_hip_pitch_joint: 2.0, right_knee_joint: 4.0, right_ankle_joint: 2.0,
    torso_joint: 3.0, left_shoulder_pitch_joint: 2.0, left_shoulder_roll_joint: 2.0, left_shoulder_yaw_joint: 2.0,
    left_elbow_joint: 2.0, right_shoulder_pitch_joint: 2.0, right_shoulder_roll_joint: 2.0, right_shoulder_yaw_joint: 2.0,
    right_elbow_joint: 2.0}
  action_scale: 0.25
  action_clip: 100.0
  history_length: 6
  history_order: newest_first
  heights: {nx: 12, ny: 8, length_x: 1.2, length_y: 0.8, offset: -1.0, scale: 1.0, clip: 1.0}
stand:
  kp: {left_hip_yaw_joint: 200.0, left_hip_roll_joint: 300.0, left_hip_pitch_joint: 600.0, left_knee_joint: 800.0,
    left_ankle_joint: 400.0, right_hip_yaw_joint: 200.0, right_hip_roll_joint: 300.0, right_hip_pitch_joint: 600.0,
    right_knee_joint: 800.0, right_ankle_joint: 400.0, torso_joint: 300.0, left_shoulder_pitch_joint: 60.0, left_shoulder_roll_joint: 60.0,
    left_shoulder_yaw_joint: 60.0, left_elbow_joint: 40.0, right_shoulder_pitch_joint: 60.0, right_shoulder_roll_joint: 60.0,
    right_shoulder_yaw_joint: 60.0, right_elbow_joint: 40.0}
  kd: {left_hip_yaw_joint: 4.0, left_hip_roll_joint: 5.0, left_hip_pitch_joint: 10.0, left_knee_joint: 13.0, left_ankle_joint: 6.5,
    right_hip_yaw_joint: 4.0, right_hip_roll_joint: 5.0, right_hip_pitch_joint: 10.0, right_knee_joint: 13.0, right_ankle_joint: 6.5,
    torso_joint: 4.0, left_shoulder_pitch_joint: 2.0, left_shoulder_roll_joint: 2.0, left_shoulder_yaw_joint: 2.0,
    left_elbow_joint: 1.5, right_shoulder_pitch_joint: 2.0, right_shoulder_roll_joint: 2.0, right_shoulder_yaw_joint: 2.0,
    right_elbow_joint: 1.5}
  standup_s: 2.0
  damping_kd: 8.0
lidar:
  body: torso_link
  pos: [0.05, 0.0, 0.68]
  rpy: [3.141592653589793, 0.0, 0.0]
safety: {state_timeout_s: 0.1, max_tilt_rad: 0.8, base_height_min: 0.6, soft_limit_margin: 0.02}
transports:
  zenoh:
    mode: peer
    connect: ['tcp/127.0.0.1:7447']
    listen: []
    key_prefix: ''
    state_timeout_s: 0.1

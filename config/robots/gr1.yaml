# Fourier GR-1 (T1 default, T2 selectable with variant / --variant). Figures: shared/facts/fourier-gr1.md.
# hardware_joints is the SDK (URDF) order; joints are matched by name everywhere. limits are Fourier's URDF's
# (fourier-robot-descriptions base_urdf/gr1t1.urdf; variants.T2.limits: gr1t2.urdf), equal to the models' joints
# (tests/models/test_vendor_fidelity.py). default_pose is Fourier's (hip -0.2618, knee 0.5236) but for the ankles,
# -0.28 instead of -0.2618: on the model built from the URDF the centre of mass sits over the ankle axis at
# Fourier's pose (~1 cm further back than on our earlier box model), and the bundled stand policy, which holds the
# pose with the policy's soft ankle gains, tips backwards; -0.275..-0.285 stand on T1 and T2.
robot: gr1
variant: T1
variants:
  T1:
    model_file: gr1_t1.xml
  T2:
    model_file: gr1_t2.xml
    limits:
      l_hip_roll: {lower: -0.09, upper: 0.79, velocity: 7.64, effort: 84.18}
      l_hip_yaw: {lower: -0.7, upper: 0.7, velocity: 9.8, effort: 65.0}
      l_hip_pitch: {lower: -1.75, upper: 0.7, velocity: 18.54, effort: 135.0}
      l_knee_pitch: {lower: -0.09, upper: 1.92, velocity: 18.53, effort: 135.0}
      l_ankle_pitch: {lower: -1.05, upper: 0.52, velocity: 10.26, effort: 41.67}
      l_ankle_roll: {lower: -0.44, upper: 0.44, velocity: 10.26, effort: 41.67}
      r_hip_roll: {lower: -0.79, upper: 0.09, velocity: 7.64, effort: 84.18}
      r_hip_yaw: {lower: -0.7, upper: 0.7, velocity: 9.8, effort: 65.0}
      r_hip_pitch: {lower: -1.75, upper: 0.7, velocity: 18.54, effort: 135.0}
      r_knee_pitch: {lower: -0.09, upper: 1.92, velocity: 18.54, effort: 135.0}
      r_ankle_pitch: {lower: -1.05, upper: 0.52, velocity: 10.26, effort: 41.67}
      r_ankle_roll: {lower: -0.44, upper: 0.44, velocity: 10.26, effort: 41.67}
      waist_yaw: {lower: -1.05, upper: 1.05, velocity: 9.8, effort: 65.0}
      waist_pitch: {lower: -0.52, upper: 1.22, velocity: 9.8, effort: 65.0}
      waist_roll: {lower: -0.7, upper: 0.7, velocity: 9.8, effort: 65.0}
      head_yaw: {lower: -2.71, upper: 2.71, velocity: 15.08, effort: 5.25}
      head_roll: {lower: -0.35, upper: 0.35, velocity: 15.08, effort: 5.25}
      head_pitch: {lower: -0.87, upper: 0.87, velocity: 15.08, effort: 5.25}
      l_shoulder_pitch: {lower: -2.79, upper: 1.92, velocity: 6.28, effort: 38.46}
      l_shoulder_roll: {lower: -0.57, upper: 2.53, velocity: 6.28, effort: 38.46}
      l_shoulder_yaw: {lower: -2.97, upper: 2.97, velocity: 5.24, effort: 30.3}
      l_elbow_pitch: {lower: -2.27, upper: 2.27, velocity: 5.24, effort: 30.3}
      l_wrist_yaw: {lower: -2.97, upper: 2.97, velocity: 16.55, effort: 13.17}
      l_wrist_pitch: {lower: -0.61, upper: 0.61, velocity: 15.08, effort: 5.25}
      l_wrist_roll: {lower: -0.87, upper: 0.96, velocity: 15.08, effort: 5.25}
      r_shoulder_pitch: {lower: -2.79, upper: 1.92, velocity: 6.28, effort: 38.46}
      r_shoulder_roll: {lower: -2.53, upper: 0.57, velocity: 6.28, effort: 38.46}
      r_shoulder_yaw: {lower: -2.97, upper: 2.97, velocity: 5.24, effort: 30.3}
      r_elbow_pitch: {lower: -2.27, upper: 2.27, velocity: 5.24, effort: 30.3}
      r_wrist_yaw: {lower: -2.97, upper: 2.97, velocity: 16.55, effort: 13.17}
      r_wrist_pitch: {lower: -0.61, upper: 0.61, velocity: 15.08, effort: 5.25}
      r_wrist_roll: {lower: -0.96, upper: 0.87, velocity: 15.08, effort: 5.25}
model:
  file: gr1_t1.xml
  base_body: base
  foot_bodies: [l_foot, r_foot]
nominal_base_height: 0.9
hardware_joints: [l_hip_roll, l_hip_yaw, l_hip_pitch, l_knee_pitch, l_ankle_pitch, l_ankle_roll, r_hip_roll, r_hip_yaw,
  r_hip_pitch, r_knee_pitch, r_ankle_pitch, r_ankle_roll, waist_yaw, waist_pitch, waist_roll, head_yaw, head_roll,
  head_pitch, l_shoulder_pitch, l_shoulder_roll, l_shoulder_yaw, l_elbow_pitch, l_wrist_yaw, l_wrist_pitch, l_wrist_roll,
  r_shoulder_pitch, r_shoulder_roll, r_shoulder_yaw, r_elbow_pitch, r_wrist_yaw, r_wrist_pitch, r_wrist_roll]
limits:
  l_hip_roll: {lower: -0.09, upper: 0.79, velocity: 12.15, effort: 48.0}
  l_hip_yaw: {lower: -0.7, upper: 0.7, velocity: 16.76, effort: 66.0}
  l_hip_pitch: {lower: -1.75, upper: 0.7, velocity: 37.38, effort: 225.0}
  l_knee_pitch: {lower: -0.09, upper: 1.92, velocity: 37.38, effort: 225.0}
  l_ankle_pitch: {lower: -1.05, upper: 0.52, velocity: 20.32, effort: 15.0}
  l_ankle_roll: {lower: -0.44, upper: 0.44, velocity: 20.32, effort: 30.0}
  r_hip_roll: {lower: -0.79, upper: 0.09, velocity: 12.15, effort: 48.0}
  r_hip_yaw: {lower: -0.7, upper: 0.7, velocity: 16.76, effort: 66.0}
  r_hip_pitch: {lower: -1.75, upper: 0.7, velocity: 37.38, effort: 225.0}
  r_knee_pitch: {lower: -0.09, upper: 1.92, velocity: 37.38, effort: 225.0}
  r_ankle_pitch: {lower: -1.05, upper: 0.52, velocity: 20.32, effort: 15.0}
  r_ankle_roll: {lower: -0.44, upper: 0.44, velocity: 20.32, effort: 30.0}
  waist_yaw: {lower: -1.05, upper: 1.05, velocity: 16.76, effort: 66.0}
  waist_pitch: {lower: -0.52, upper: 1.22, velocity: 16.76, effort: 66.0}
  waist_roll: {lower: -0.7, upper: 0.7, velocity: 16.76, effort: 66.0}
  head_yaw: {lower: -2.71, upper: 2.71, velocity: 27.96, effort: 3.95}
  head_roll: {lower: -0.35, upper: 0.35, velocity: 27.96, effort: 3.95}
  head_pitch: {lower: -0.87, upper: 0.87, velocity: 27.96, effort: 3.95}
  l_shoulder_pitch: {lower: -2.79, upper: 1.92, velocity: 9.11, effort: 38.0}
  l_shoulder_roll: {lower: -0.57, upper: 3.27, velocity: 9.11, effort: 38.0}
  l_shoulder_yaw: {lower: -2.97, upper: 2.97, velocity: 7.33, effort: 30.0}
  l_elbow_pitch: {lower: -2.27, upper: 2.27, velocity: 7.33, effort: 30.0}
  l_wrist_yaw: {lower: -2.97, upper: 2.97, velocity: 24.4, effort: 10.2}
  l_wrist_pitch: {lower: -0.61, upper: 0.61, velocity: 27.96, effort: 3.95}
  l_wrist_roll: {lower: -0.87, upper: 0.96, velocity: 27.96, effort: 3.95}
  r_shoulder_pitch: {lower: -2.79, upper: 1.92, velocity: 9.11, effort: 38.0}
  r_shoulder_roll: {lower: -3.27, upper: 0.57, velocity: 9.11, effort: 38.0}
  r_shoulder_yaw: {lower: -2.97, upper: 2.97, velocity: 7.33, effort: 30.0}
  r_elbow_pitch: {lower: -2.27, upper: 2.27, velocity: 7.33, effort: 30.0}
  r_wrist_yaw: {lower: -2.97, upper: 2.97, velocity: 24.4, effort: 10.2}
  r_wrist_pitch: {lower: -0.61, upper: 0.61, velocity: 27.96, effort: 3.95}
  r_wrist_roll: {lower: -0.96, upper: 0.87, velocity: 27.96, effort: 3.95}
default_pose: {l_hip_roll: 0.0, l_hip_yaw: 0.0, l_hip_pitch: -0.2618, l_knee_pitch: 0.5236, l_ankle_pitch: -0.28,
  l_ankle_roll: 0.0, r_hip_roll: 0.0, r_hip_yaw: 0.0, r_hip_pitch: -0.2618, r_knee_pitch: 0.5236, r_ankle_pitch: -0.28,
  r_ankle_roll: 0.0, waist_yaw: 0.0, waist_pitch: 0.0, waist_roll: 0.0, head_yaw: 0.0, head_roll: 0.0, head_pitch: 0.0,
  l_shoulder_pitch: 0.0, l_shoulder_roll: 0.2, l_shoulder_yaw: 0.0, l_elbow_pitch: -0.3, l_wrist_yaw: 0.0, l_wrist_pitch: 0.0,
  l_wrist_roll: 0.0, r_shoulder_pitch: 0.0, r_shoulder_roll: -0.2, r_shoulder_yaw: 0.0, r_elbow_pitch: -0.3, r_wrist_yaw: 0.0,
  r_wrist_pitch: 0.0, r_wrist_roll: 0.0}
policy:
  joints: [l_hip_roll, l_hip_yaw, l_hip_pitch, l_knee_pitch, l_ankle_pitch, l_ankle_roll, r_hip_roll, r_hip_yaw,
    r_hip_pitch, r_knee_pitch, r_ankle_pitch, r_ankle_roll, waist_yaw, waist_pitch, waist_roll, l_shoulder_pitch,
    l_shoulder_roll, l_shoulder_yaw, l_elbow_pitch, r_shoulder_pitch, r_shoulder_roll, r_shoulder_yaw, r_elbow_pitch]
  kp: {l_hip_roll: 251.6, l_hip_yaw: 362.5, l_hip_pitch: 200.0, l_knee_pitch: 200.0, l_ankle_pitch: 10.98, l_ankle_roll: 10.98,
    r_hip_roll: 251.6, r_hip_yaw: 362.5, r_hip_pitch: 200.0, r_knee_pitch: 200.0, r_ankle_pitch: 10.98, r_ankle_roll: 10.98,
    waist_yaw: 362.5, waist_pitch: 362.5, waist_roll: 362.5, l_shoulder_pitch: 92.85, l_shoulder_roll: 92.85, l_shoulder_yaw: 112.06,
    l_elbow_pitch: 112.06, r_shoulder_pitch: 92.85, r_shoulder_roll: 92.85, r_shoulder_yaw: 112.06, r_elbow_pitch: 112.06}
  kd: {l_hip_roll: 14.7, l_hip_yaw: 10.1, l_hip_pitch: 11.0, l_knee_pitch: 11.0, l_ankle_pitch: 0.6, l_ankle_roll: 0.6,
    r_hip_roll: 14.7, r_hip_yaw: 10.1, r_hip_pitch: 11.0, r_knee_pitch: 11.0, r_ankle_pitch: 0.6, r_ankle_roll: 0.6,
    waist_yaw: 10.1, waist_pitch: 10.1, waist_roll: 10.1, l_shoulder_pitch: 2.575, l_shoulder_roll: 2.575, l_shoulder_yaw: 3.1,
    l_elbow_pitch: 3.1, r_shoulder_pitch: 2.575, r_shoulder_roll: 2.575, r_shoulder_yaw: 3.1, r_elbow_pitch: 3.1}
  action_scale: 0.25
  action_clip: 100.0
  history_length: 6
  history_order: newest_first
  heights: {nx: 12, ny: 8, length_x: 1.2, length_y: 0.8, offset: -0.9, scale: 1.0, clip: 1.0}
stand:
  kp: {l_hip_roll: 300.0, l_hip_yaw: 200.0, l_hip_pitch: 400.0, l_knee_pitch: 1000.0, l_ankle_pitch: 300.0, l_ankle_roll: 100.0,
    r_hip_roll: 300.0, r_hip_yaw: 200.0, r_hip_pitch: 400.0, r_knee_pitch: 1000.0, r_ankle_pitch: 300.0, r_ankle_roll: 100.0,
    waist_yaw: 200.0, waist_pitch: 200.0, waist_roll: 200.0, head_yaw: 20.0, head_roll: 20.0, head_pitch: 20.0,
    l_shoulder_pitch: 60.0, l_shoulder_roll: 60.0, l_shoulder_yaw: 60.0, l_elbow_pitch: 40.0, l_wrist_yaw: 15.0,
    l_wrist_pitch: 15.0, l_wrist_roll: 15.0, r_shoulder_pitch: 60.0, r_shoulder_roll: 60.0, r_shoulder_yaw: 60.0,
    r_elbow_pitch: 40.0, r_wrist_yaw: 15.0, r_wrist_pitch: 15.0, r_wrist_roll: 15.0}
  kd: {l_hip_roll: 8.0, l_hip_yaw: 6.0, l_hip_pitch: 10.0, l_knee_pitch: 12.0, l_ankle_pitch: 5.0, l_ankle_roll: 3.0,
    r_hip_roll: 8.0, r_hip_yaw: 6.0, r_hip_pitch: 10.0, r_knee_pitch: 12.0, r_ankle_pitch: 5.0, r_ankle_roll: 3.0,
    waist_yaw: 5.0, waist_pitch: 5.0, waist_roll: 5.0, head_yaw: 0.5, head_roll: 0.5, head_pitch: 0.5, l_shoulder_pitch: 2.0,
    l_shoulder_roll: 2.0, l_shoulder_yaw: 2.0, l_elbow_pitch: 1.5, l_wrist_yaw: 0.5, l_wrist_pitch: 0.5, l_wrist_roll: 0.5,
    r_shoulder_pitch: 2.0, r_shoulder_roll: 2.0, r_shoulder_yaw: 2.0, r_elbow_pitch: 1.5, r_wrist_yaw: 0.5, r_wrist_pitch: 0.5,
    r_wrist_roll: 0.5}
  standup_s: 2.0
  damping_kd: 5.0
lidar:
  body: head_pitch
  pos: [0.08, 0.0, 0.1]
  rpy: [3.141592653589793, 0.0, 0.0]
safety: {state_timeout_s: 0.1, max_tilt_rad: 0.8, base_height_min: 0.5, soft_limit_margin: 0.02}
# Actuator links. fsa-udp: GR-1 as shipped (facts: fourier-gr1.md; host 192.168.137.1, actuators on the fast port
# 2335). Torque constants (N*m/A at the output) are approximations: check them against the actuators' labels.
# can: a GR-1 rebuilt on MIT-mode CAN actuators (facts: can-mit-actuators.md); buses, ids and motor models are an
# assumed layout, the ranges typical of such motors, sized so the stand and policy gains fit. The ankle slots
# hold the ankle motors (pitch slot: upper motor, roll slot: lower). pimd-emulate serves both on loopback and writes
# the addresses it serves (--write-endpoints), which then replace the ones here.
transports:
  fsa-udp:
    firmware: v1
    bind_ip: 0.0.0.0
    reply_timeout_s: 0.006
    loss_limit: 5
    error_poll_ticks: 50
    discovery_timeout_s: 0.2
    discovery_tries: 3
    stop_damping_s: 0.5
    imu: {kind: hipnuc, device: /dev/ttyUSB0}
    actuators:
      l_hip_roll: {ip: 192.168.137.70, torque_constant: 1.8}
      l_hip_yaw: {ip: 192.168.137.71, torque_constant: 1.8}
      l_hip_pitch: {ip: 192.168.137.72, torque_constant: 2.5}
      l_knee_pitch: {ip: 192.168.137.73, torque_constant: 2.5}
      l_ankle_pitch: {ip: 192.168.137.74, torque_constant: 0.9}
      l_ankle_roll: {ip: 192.168.137.75, torque_constant: 0.9}
      r_hip_roll: {ip: 192.168.137.50, torque_constant: 1.8}
      r_hip_yaw: {ip: 192.168.137.51, torque_constant: 1.8}
      r_hip_pitch: {ip: 192.168.137.52, torque_constant: 2.5}
      r_knee_pitch: {ip: 192.168.137.53, torque_constant: 2.5}
      r_ankle_pitch: {ip: 192.168.137.54, torque_constant: 0.9}
      r_ankle_roll: {ip: 192.168.137.55, torque_constant: 0.9}
      waist_yaw: {ip: 192.168.137.90, torque_constant: 1.8}
      waist_pitch: {ip: 192.168.137.91, torque_constant: 1.8}
      waist_roll: {ip: 192.168.137.92, torque_constant: 1.8}
      head_yaw: {ip: 192.168.137.93, torque_constant: 0.6}
      head_roll: {ip: 192.168.137.94, torque_constant: 0.6}
      head_pitch: {ip: 192.168.137.95, torque_constant: 0.6}
      l_shoulder_pitch: {ip: 192.168.137.10, torque_constant: 1.2}
      l_shoulder_roll: {ip: 192.168.137.11, torque_constant: 1.2}
      l_shoulder_yaw: {ip: 192.168.137.12, torque_constant: 1.2}
      l_elbow_pitch: {ip: 192.168.137.13, torque_constant: 1.2}
      l_wrist_yaw: {ip: 192.168.137.14, torque_constant: 0.6}
      l_wrist_pitch: {ip: 192.168.137.15, torque_constant: 0.6}
      l_wrist_roll: {ip: 192.168.137.16, torque_constant: 0.6}
      r_shoulder_pitch: {ip: 192.168.137.30, torque_constant: 1.2}
      r_shoulder_roll: {ip: 192.168.137.31, torque_constant: 1.2}
      r_shoulder_yaw: {ip: 192.168.137.32, torque_constant: 1.2}
      r_elbow_pitch: {ip: 192.168.137.33, torque_constant: 1.2}
      r_wrist_yaw: {ip: 192.168.137.34, torque_constant: 0.6}
      r_wrist_pitch: {ip: 192.168.137.35, torque_constant: 0.6}
      r_wrist_roll: {ip: 192.168.137.36, torque_constant: 0.6}
  can:
    reply_timeout_s: 0.006
    loss_limit: 5
    discovery_timeout_s: 0.2
    discovery_tries: 3
    stop_damping_s: 0.5
    imu: {kind: hipnuc, device: /dev/ttyUSB0}
    buses:
      can0: {interface: socketcan, channel: can0, bitrate: 1000000}
      can1: {interface: socketcan, channel: can1, bitrate: 1000000}
      can2: {interface: socketcan, channel: can2, bitrate: 1000000}
      can3: {interface: socketcan, channel: can3, bitrate: 1000000}
    models:
      large: {position: [-12.5, 12.5], velocity: [-45.0, 45.0], kp: [0.0, 1500.0], kd: [0.0, 50.0], torque: [-250.0, 250.0]}
      medium: {position: [-12.5, 12.5], velocity: [-50.0, 50.0], kp: [0.0, 500.0], kd: [0.0, 10.0], torque: [-60.0, 60.0]}
      small: {position: [-12.5, 12.5], velocity: [-65.0, 65.0], kp: [0.0, 500.0], kd: [0.0, 5.0], torque: [-18.0, 18.0]}
    motors:
      l_hip_roll: {bus: can0, id: 1, model: large}
      l_hip_yaw: {bus: can0, id: 2, model: large}
      l_hip_pitch: {bus: can0, id: 3, model: large}
      l_knee_pitch: {bus: can0, id: 4, model: large}
      l_ankle_pitch: {bus: can0, id: 5, model: medium}
      l_ankle_roll: {bus: can0, id: 6, model: medium}
      r_hip_roll: {bus: can1, id: 7, model: large}
      r_hip_yaw: {bus: can1, id: 8, model: large}
      r_hip_pitch: {bus: can1, id: 9, model: large}
      r_knee_pitch: {bus: can1, id: 10, model: large}
      r_ankle_pitch: {bus: can1, id: 11, model: medium}
      r_ankle_roll: {bus: can1, id: 12, model: medium}
      waist_yaw: {bus: can2, id: 13, model: large}
      waist_pitch: {bus: can2, id: 14, model: large}
      waist_roll: {bus: can2, id: 15, model: large}
      head_yaw: {bus: can2, id: 16, model: small}
      head_roll: {bus: can2, id: 17, model: small}
      head_pitch: {bus: can2, id: 18, model: small}
      l_shoulder_pitch: {bus: can2, id: 19, model: medium}
      l_shoulder_roll: {bus: can2, id: 20, model: medium}
      l_shoulder_yaw: {bus: can2, id: 21, model: medium}
      l_elbow_pitch: {bus: can2, id: 22, model: medium}
      l_wrist_yaw: {bus: can2, id: 23, model: small}
      l_wrist_pitch: {bus: can2, id: 24, model: small}
      l_wrist_roll: {bus: can2, id: 25, model: small}
      r_shoulder_pitch: {bus: can3, id: 26, model: medium}
      r_shoulder_roll: {bus: can3, id: 27, model: medium}
      r_shoulder_yaw: {bus: can3, id: 28, model: medium}
      r_elbow_pitch: {bus: can3, id: 29, model: medium}
      r_wrist_yaw: {bus: can3, id: 30, model: small}
      r_wrist_pitch: {bus: can3, id: 31, model: small}
      r_wrist_roll: {bus: can3, id: 32, model: small}

# pimd policy description for Fourier's GR-1 lower-limb walker (FFTAI/Wiki-GRx-Mujoco,
# run/policy/walk_model_jit.pt; GPL-3.0, not shipped with pimd: get it from there).
# Facts about the module's inputs, read from Fourier's sim2sim script and config
# (run/scripts/mjsim.py, run/robots/robot_config/GR1_mj_config.py); no weights.
#   pimd-export --from torchscript walk_model_jit.pt --describe docs/examples/fourier_gr1_walk.yaml \
#       --robot gr1 -o gr1_fourier_walk
robot: gr1
# the network's action order
joints: [l_hip_roll, l_hip_yaw, l_hip_pitch, l_knee_pitch, l_ankle_pitch,
         r_hip_roll, r_hip_yaw, r_hip_pitch, r_knee_pitch, r_ankle_pitch]
default_pose: [0.0, 0.0, -0.2618, 0.5236, -0.2618, 0.0, 0.0, -0.2618, 0.5236, -0.2618]
kp: [57.0, 43.0, 114.0, 114.0, 15.3, 57.0, 43.0, 114.0, 114.0, 15.3]
kd: [5.7, 4.3, 11.4, 11.4, 1.53, 5.7, 4.3, 11.4, 11.4, 1.53]   # kp / 10
observation:
  terms:                        # 39 = 3 + 3 + 3 + 10 + 10 + 10, every scale 1.0
    - {name: base_ang_vel}      # body frame, rad/s
    - {name: projected_gravity}
    - {name: commands}          # vx, vy (m/s), yaw rate (rad/s), unscaled
    - {name: joint_pos}         # q - default
    - {name: joint_vel}
    - {name: last_action}       # the previous action, after its clip
  clip: 100.0
  history: 1
action:
  scale: [1.0]                  # target = default + action
  clip: 100.0
  lower: [-0.4391, -1.0491, -2.0991, -0.4391, -1.3991, -1.1391, -1.0491, -2.0991, -0.4391, -1.3991]
  upper: [1.1391, 1.0491, 1.0491, 2.2691, 0.8691, 0.4391, 1.0491, 1.0491, 2.2691, 0.8691]
# Rigid in Fourier's training: ankle roll held at 0 (through the parallel-ankle mapping, like any
# joint); the waist and arms, not named here, are held at the config's default pose with its policy
# gains (waist kp 362.5: with the stand gains' 200 the walker fell within 2 s).
hold:
  l_ankle_roll: {target: 0.0, kp: 100.0, kd: 3.0}
  r_ankle_roll: {target: 0.0, kp: 100.0, kd: 3.0}
dt: 0.02
decimation: 20                  # their sim: 0.001 s physics, the policy every 20 steps

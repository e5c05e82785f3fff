# The physical belt (wrist_belt, 69.5 Hz torsion mode) controlled at 1 kHz by belt_control
# (one process, one loop thread): load after paper.yaml and wrist_belt.yaml:
#   belt_control --ros-args --params-file config/paper.yaml --params-file config/wrist_belt.yaml \
#     --params-file config/wrist_belt_1khz.yaml
# Scenario (docs/results.md): a torsion of 3 mrad, then a 1 N*m load-torque step at 0.1 s.
belt_plant:
  ros__parameters:
    rate_hz: 1000.0             # Hz, the loop period 1 ms
    initial_alpha: 0.003        # rad
    initial_alpha_dot: 0.0      # rad/s
    load_step_torque: 1.0       # N*m
    load_step_time: 0.1         # s (plant time)
    command_timeout: 0.005      # s, five loop periods
belt_mpc:
  ros__parameters:
    rate_hz: 1000.0             # Hz
    preset: wrist_belt
belt_smc:
  ros__parameters:
    rate_hz: 1000.0             # Hz
    preset: wrist_belt
belt_control:
  ros__parameters:
    keep_hot: true

# The physical belt (wrist_belt, 69.5 Hz torsion mode) controlled at 1 kHz by belt_control
# (one process, one loop thread): load after paper.yaml and wrist_belt.yaml:
#   belt_control --ros-args --params-file config/paper.yaml --params-file config/wrist_belt.yaml \
#     --params-file config/wrist_belt_1khz.yaml
# Scenario (docs/results.md): a torsion of 3 mrad, then a 1 N*m load-torque step at 0.1 s.
# Every value is under /** (docs/nodes.md, "Parameter precedence"), so `-p name:=value` after
# this file wins and the file applies under a namespace. The plant, both controllers and
# belt_control all run at 1 kHz, and both controllers use their wrist_belt preset.
/**:
  ros__parameters:
    rate_hz: 1000.0             # Hz, plant tick and control rate (the loop period 1 ms)
    preset: wrist_belt          # MPC: N = 20 at 1 ms; SMC: scaled to the physical set
    initial_alpha: 0.003        # rad
    initial_alpha_dot: 0.0      # rad/s
    load_step_torque: 1.0       # N*m
    load_step_time: 0.1         # s (plant time)
    command_timeout: 0.005      # s, five loop periods
    keep_hot: true              # belt_control: the inactive controller computes every cycle

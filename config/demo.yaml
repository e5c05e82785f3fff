# The ROS part of the demo (tools/demo): the paper scenario of paper.yaml with the
# controllers that settle it: the recommended MPC and the tuned SMC (docs/mpc.md, docs/smc.md).
# The paper-faithful presets are compared headless in the same run (docs/results.md).
# Load after paper.yaml; overrides only what differs.
belt_mpc:
  ros__parameters:
    preset: recommended

belt_smc:
  ros__parameters:
    preset: tuned

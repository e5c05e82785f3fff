# The ROS part of the demo (tools/demo): the paper scenario of paper.yaml with the
# controllers that settle it: the recommended MPC and the tuned SMC (docs/mpc.md, docs/smc.md).
# The paper-faithful presets are compared headless in the same run (docs/results.md).
# Load after paper.yaml; overrides only what differs.
#
# The one file with node-named sections: the two controllers need different presets under
# the same parameter name. A node-named value wins over -p preset:=...; override it with
# -p belt_mpc:preset:=paper (docs/nodes.md, "Parameter precedence"). Under a namespace use the
# full name (/joint1/belt_mpc:) or the launch arguments mpc_preset / smc_preset.
belt_mpc:
  ros__parameters:
    preset: recommended       # paper | recommended | adaptive

belt_smc:
  ros__parameters:
    preset: tuned             # paper | tuned

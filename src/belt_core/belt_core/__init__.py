"""beltdrive control-loop core: model, parameters, integrators, MPC, SMC, plant, simulator.

Everything here may run inside the control loop; it imports no rclpy, matplotlib or mcap.
"""

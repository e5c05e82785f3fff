"""rclpy helpers shared by the beltdrive nodes.

QoS profiles, parameter bridging, diagnostics, the lifecycle controller-node base.
"""

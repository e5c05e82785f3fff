"""beltdrive core: model, controllers, simulator and metrics. No rclpy import anywhere here."""

"""After the run: metrics, reports, figures, sweeps and the paper comparison (no rclpy)."""

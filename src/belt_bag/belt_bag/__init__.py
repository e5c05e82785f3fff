"""MCAP recorder and replayer for beltdrive (ROS 2 bags without rosbag2), and offline re-evaluation."""

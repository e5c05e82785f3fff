"""MCAP recorder and replayer for beltdrive (ROS 2 bags, no rosbag2), offline re-evaluation."""

"""Read and write rosbag2-style MCAP bags without ROS: the bag files and their decoded logs."""

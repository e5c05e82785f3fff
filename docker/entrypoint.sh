#!/bin/bash
# Source ROS 2 Jazzy and the workspace overlay, then run the command (default: the plant node).
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
exec "$@"

# beltdrive on the official ROS 2 Jazzy image (Ubuntu 24.04, Python 3.12).
#   docker build -t beltdrive .
#   docker run --rm -it beltdrive                                   # the plant node (default)
#   docker run --rm -it beltdrive ros2 run belt_mpc_node belt_mpc  # any other executable
#   docker run --rm -it beltdrive ros2 launch belt_bringup belt_demo.launch.py
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
# numpy comes from Ubuntu (1.26), not pip: Jazzy's message extensions are compiled against
# numpy 1.x and do not import under numpy 2 (the project's code runs on both).
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-pip python3-numpy \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
# Every other pin is the pip-only setup's: requirements.lock, less numpy, is the constraints file.
COPY requirements.lock requirements.docker.in /ws/
RUN grep -v '^numpy==' /ws/requirements.lock > /ws/constraints.txt \
 && pip3 install --no-cache-dir --break-system-packages \
      -c /ws/constraints.txt -r /ws/requirements.docker.in \
 && python3 -c 'import numpy, sensor_msgs.msg; assert numpy.__version__.startswith("1.")'

COPY src /ws/src
COPY config /ws/config
RUN source /opt/ros/jazzy/setup.bash && colcon build --event-handlers console_direct-

COPY docker/entrypoint.sh /entrypoint.sh
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "belt_plant_node", "belt_plant", "--ros-args", "--params-file", "/ws/config/paper.yaml"]

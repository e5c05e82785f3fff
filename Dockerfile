# beltdrive on the official ROS 2 Jazzy image (Ubuntu 24.04, Python 3.12).
#   docker build -t beltdrive .
#   docker run --rm -it beltdrive                                   # the plant node (default)
#   docker run --rm -it beltdrive ros2 run belt_mpc_node belt_mpc  # any other executable
#   docker run --rm -it beltdrive ros2 launch belt_bringup belt_demo.launch.py
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-pip \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
# Same pins as the pip-only setup: requirements.lock is the constraints file.
COPY requirements.lock requirements.docker.in /ws/
RUN pip3 install --no-cache-dir --break-system-packages \
      -c /ws/requirements.lock -r /ws/requirements.docker.in

COPY src /ws/src
COPY config /ws/config
RUN source /opt/ros/jazzy/setup.bash && colcon build --event-handlers console_direct-

COPY docker/entrypoint.sh /entrypoint.sh
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "belt_plant_node", "belt_plant", "--ros-args", "--params-file", "/ws/config/paper.yaml"]

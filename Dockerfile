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
# The pins are those of the py312-np1 test platform (Python 3.12 + numpy 1.26, tools/test runs
# the whole suite on it): requirements-py312.lock is the constraints file as it is, and the
# build stops unless Ubuntu's numpy is the version that lock pins.
COPY requirements-py312.lock requirements.docker.in /ws/
RUN pip3 install --no-cache-dir --break-system-packages \
      -c /ws/requirements-py312.lock -r /ws/requirements.docker.in \
 && test "$(python3 -c 'import numpy, sensor_msgs.msg; print(numpy.__version__)')" \
      = "$(sed -n 's/^numpy==//p' /ws/requirements-py312.lock)"

COPY src /ws/src
COPY config /ws/config
RUN source /opt/ros/jazzy/setup.bash && colcon build --event-handlers console_direct-

COPY docker/entrypoint.sh /entrypoint.sh
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "belt_plant_node", "belt_plant", "--ros-args", "--params-file", "/ws/config/paper.yaml"]

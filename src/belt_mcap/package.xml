<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_mcap</name>
  <version>0.1.0</version>
  <description>
    rosbag2-style MCAP I/O of beltdrive without ROS: the bag writer and reader, and decoded
    logs of a run. Imports no rclpy.
  </description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>belt_core</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- mcap, mcap_ros2 and zstandard have no rosdep keys on Jazzy; they come from pip
       (requirements.lock, requirements.docker.in). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

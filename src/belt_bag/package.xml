<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_bag</name>
  <version>0.1.0</version>
  <description>MCAP recorder and replayer for beltdrive (ROS 2 bags without rosbag2), and offline re-evaluation.</description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>belt_core</exec_depend>
  <exec_depend>belt_mcap</exec_depend>
  <exec_depend>belt_ros</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

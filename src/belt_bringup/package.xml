<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_bringup</name>
  <version>0.1.0</version>
  <description>Launch files, configs and the demo of beltdrive (belt_demo, and belt_excite, the identification experiment).</description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>belt_core</exec_depend>
  <exec_depend>belt_mcap</exec_depend>
  <exec_depend>belt_analysis</exec_depend>
  <exec_depend>belt_ros</exec_depend>
  <exec_depend>belt_plant_node</exec_depend>
  <exec_depend>belt_mpc_node</exec_depend>
  <exec_depend>belt_smc_node</exec_depend>
  <exec_depend>belt_excitation_node</exec_depend>
  <exec_depend>belt_bag</exec_depend>
  <exec_depend>belt_control</exec_depend>
  <exec_depend>belt_verify</exec_depend>
  <exec_depend>belt_live</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

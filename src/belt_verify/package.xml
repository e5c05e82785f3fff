<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_verify</name>
  <version>0.1.0</version>
  <description>Verification harness of beltdrive: the fault cases (belt_faults), the soak (belt_soak), the probe that watches and drives a graph, and the process supervisor.</description>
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
  <exec_depend>belt_bag</exec_depend>
  <exec_depend>belt_control</exec_depend>
  <exec_depend>belt_excitation_node</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

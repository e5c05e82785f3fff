<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_control</name>
  <version>0.1.0</version>
  <description>The one-process arrangements of beltdrive: belt_control (joint and controllers in one real-time loop) and belt_composed (the nodes on one executor).</description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>belt_core</exec_depend>
  <exec_depend>belt_ros</exec_depend>
  <exec_depend>belt_plant_node</exec_depend>
  <exec_depend>belt_mpc_node</exec_depend>
  <exec_depend>belt_smc_node</exec_depend>
  <exec_depend>belt_excitation_node</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

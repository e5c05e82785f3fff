<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_core</name>
  <version>0.1.0</version>
  <description>
    Control-loop core of beltdrive: the belt torsion model, parameters, integrators,
    linearisation, MPC (OSQP) and SMC controllers, the plant and the closed-loop simulator.
    Imports no rclpy, matplotlib or mcap.
  </description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>belt_native</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- osqp and daqp have no rosdep keys on Jazzy; they come from pip
       (requirements.lock, requirements.docker.in). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

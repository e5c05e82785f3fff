<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_analysis</name>
  <version>0.1.0</version>
  <description>
    What runs after the loop: metrics, bag reports, figures, parameter sweeps and the
    comparison with the paper's claims (belt_sim, belt_report, belt_sweep). Imports no rclpy.
  </description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>belt_core</exec_depend>
  <exec_depend>belt_mcap</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

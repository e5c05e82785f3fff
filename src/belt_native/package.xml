<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>belt_native</name>
  <version>0.1.0</version>
  <description>
    Compiled kernels of beltdrive's control loop (a small C extension, no dependencies beyond
    the Python headers): the MPC's linearisation, condensing and extraction around DAQP, and
    the plant's RK4 hold step. belt_core uses them when they are built and falls back to its
    numpy reference path, with a message, when they are not.
  </description>
  <maintainer email="maintainers@beltdrive.invalid">beltdrive maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- The C extension is optional: without a compiler or the Python headers the package
       installs without it (belt_core then runs its reference path). -->
  <build_depend>python3-dev</build_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler layout for beltdrive bags (docs/reports.md): File > Load layout, then load the
     .mcap (or File > Load data with this layout). Series names are PlotJuggler's ROS 2
     parsers': JointState as /topic/<joint name>/<field>, other messages as /topic/field/... -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="belt">
   <Container>
    <DockSplitter count="3" orientation="-" sizes="0.333;0.333;0.334">
     <DockArea name="torsion angle alpha [rad]">
      <plot flip_x="false" flip_y="false" mode="TimeSeries" style="Lines">
       <range bottom="-1.2" left="0" right="10" top="1.2"/>
       <limitY/>
       <curve color="#1f77b4" name="/belt/joint_state/belt_torsion/position"/>
      </plot>
     </DockArea>
     <DockArea name="angular velocity alpha_dot [rad/s]">
      <plot flip_x="false" flip_y="false" mode="TimeSeries" style="Lines">
       <range bottom="-5" left="0" right="10" top="5"/>
       <limitY/>
       <curve color="#1f77b4" name="/belt/joint_state/belt_torsion/velocity"/>
      </plot>
     </DockArea>
     <DockArea name="torque [N*m]: applied and commands">
      <plot flip_x="false" flip_y="false" mode="TimeSeries" style="Steps">
       <range bottom="-5.5" left="0" right="10" top="5.5"/>
       <limitY/>
       <curve color="#000000" name="/belt/joint_state/belt_torsion/effort"/>
       <curve color="#1f77b4" name="/belt/mpc/torque_cmd/wrench/torque/z"/>
       <curve color="#ff7f0e" name="/belt/smc/torque_cmd/wrench/torque/z"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad MCAP"/>
  <plugin ID="DataLoad ROS2 bags">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>

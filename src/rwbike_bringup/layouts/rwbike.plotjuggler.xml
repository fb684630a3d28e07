<?xml version='1.0' encoding='UTF-8'?>
<!-- rwbike: a run of the balancing bike in PlotJuggler (docs/viewers.md). Curve names are
     PlotJuggler's for ROS 2 messages: JointState as <topic>/<joint>/position|velocity,
     DiagnosticArray as /diagnostics/<hardware_id>/<status name>/<key>. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="rwbike">
   <Container>
    <DockSplitter count="2" orientation="|" sizes="0.6;0.4">
     <DockSplitter count="3" orientation="-" sizes="0.34;0.33;0.33">
      <DockArea name="tilt (rad): true and estimate">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0.000000" right="3.000000" bottom="-0.060000" top="0.060000"/>
        <limitY/>
        <curve name="/state/true/tilt_joint/position" color="#1f77b4"/>
        <curve name="/state/estimate/tilt_joint/position" color="#d62728"/>
       </plot>
      </DockArea>
      <DockArea name="wheel speed (rad/s): true, encoder, estimate">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0.000000" right="3.000000" bottom="-60.000000" top="60.000000"/>
        <limitY/>
        <curve name="/state/true/reaction_wheel_joint/velocity" color="#1f77b4"/>
        <curve name="/wheel/joint_states/reaction_wheel_joint/velocity" color="#2ca02c"/>
        <curve name="/state/estimate/reaction_wheel_joint/velocity" color="#d62728"/>
       </plot>
      </DockArea>
      <DockArea name="motor voltage (V) against its limits">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0.000000" right="3.000000" bottom="-13.000000" top="13.000000"/>
        <limitY min="-13" max="13"/>
        <curve name="/motor/voltage_cmd/data" color="#1f77b4"/>
        <curve name="/diagnostics/rwbike_sim/plant: simulated plant/applied_voltage_v" color="#ff7f0e"/>
        <curve name="voltage_limit_v" color="#7f7f7f"/>
        <curve name="-voltage_limit_v" color="#7f7f7f"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter count="3" orientation="-" sizes="0.34;0.33;0.33">
      <DockArea name="estimator: gyro bias (rad/s)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0.000000" right="3.000000" bottom="0.000000" top="0.020000"/>
        <limitY/>
        <curve name="/diagnostics/rwbike_imu/imu_filter: complementary filter/gyro_bias_x_rad_s" color="#9467bd"/>
       </plot>
      </DockArea>
      <DockArea name="estimator: accelerometer weight (0..1)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0.000000" right="3.000000" bottom="0.000000" top="1.100000"/>
        <limitY min="0" max="1.1"/>
        <curve name="/diagnostics/rwbike_imu/imu_filter: complementary filter/accel_weight" color="#8c564b"/>
       </plot>
      </DockArea>
      <DockArea name="controller: solve time (s)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0.000000" right="3.000000" bottom="0.000000" top="0.010000"/>
        <limitY/>
        <curve name="/diagnostics//controller/controller: control loop/solve_time_last_s" color="#1f77b4"/>
        <curve name="/diagnostics//controller/controller: control loop/solve_time_max_s" color="#d62728"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins/>
 <customMathEquations>
  <snippet name="voltage_limit_v">
   <global></global>
   <function>return 12.0</function>
   <linked_source>/motor/voltage_cmd/data</linked_source>
  </snippet>
  <snippet name="-voltage_limit_v">
   <global></global>
   <function>return -12.0</function>
   <linked_source>/motor/voltage_cmd/data</linked_source>
  </snippet>
 </customMathEquations>
 <snippets/>
</root>

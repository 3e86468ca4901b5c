<?xml version='1.0' encoding='UTF-8'?>
<!-- hydraulic_arc: one bag's run at a glance (docs/layouts.md). Topics as the package records
     them in the root namespace; for a namespaced rig bag replace "/angle", "/controller_state",
     ... by "/axis/angle", ... (docs/layouts.md has the one-line sed). -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="hydraulic_arc" containers="1">
   <Container>
    <DockSplitter orientation="-" count="4" sizes="0.25;0.25;0.25;0.25">
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="θ and y_d (rad)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/angle/axis/position" color="#1f77b4"/>
        <curve name="/controller_state/yd/position" color="#d62728"/>
       </plot>
      </DockArea>
      <DockArea name="e = θ − y_d (rad)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/controller_state/e/position" color="#1f77b4"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="u (V): sent, before the supervisor, on the wire">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/controller_state/u/position" color="#1f77b4"/>
        <curve name="/controller_state/u_unsaturated/position" color="#d62728"/>
        <curve name="/valve_command/data" color="#2ca02c"/>
       </plot>
      </DockArea>
      <DockArea name="P_L (Pa)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/load_pressure/fluid_pressure" color="#1f77b4"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="Ĵ (kg·m²) and B̂_m (N·m·s/rad)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/controller_state/j_hat/position" color="#1f77b4"/>
        <curve name="/controller_state/b_hat/position" color="#d62728"/>
       </plot>
      </DockArea>
      <DockArea name="T̂ with the varying band (39) and its projection bounds (N·m)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/controller_state/t_hat/position" color="#1f77b4"/>
        <curve name="/controller_state/t_low/position" color="#d62728"/>
        <curve name="/controller_state/t_high/position" color="#2ca02c"/>
        <curve name="/controller_state/t_proj_low/position" color="#ff7f0e"/>
        <curve name="/controller_state/t_proj_high/position" color="#9467bd"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="1" sizes="1">
      <DockArea name="fault bits (1 timeout, 2 implausible, 4 following error, 8 soft limit, 16 stamp, 32 period, 64 foreign commander, 128 joint missing) and valve_enable">
       <plot mode="TimeSeries" style="Steps" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/controller_state/fault/position" color="#1f77b4"/>
        <curve name="/valve_enable/data" color="#d62728"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <customMathEquations/>
 <snippets/>
</root>

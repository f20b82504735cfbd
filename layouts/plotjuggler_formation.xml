<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget parent="main_window" name="Main Window">
  <Tab tab_name="errors" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="position error e_p = p - p* [m, NED]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle1/control/terms/e_p_x" color="#ff7f0e"/>
       <curve name="/vehicle1/control/terms/e_p_y" color="#9467bd"/>
       <curve name="/vehicle1/control/terms/e_p_z" color="#7f7f7f"/>
       <curve name="/vehicle2/control/terms/e_p_x" color="#2ca02c"/>
       <curve name="/vehicle2/control/terms/e_p_y" color="#8c564b"/>
       <curve name="/vehicle2/control/terms/e_p_z" color="#bcbd22"/>
       <curve name="/vehicle3/control/terms/e_p_x" color="#d62728"/>
       <curve name="/vehicle3/control/terms/e_p_y" color="#e377c2"/>
       <curve name="/vehicle3/control/terms/e_p_z" color="#17becf"/>
      </plot>
     </DockArea>
     <DockArea name="velocity error e_v = v - v* [m/s, NED]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle1/control/terms/e_v_x" color="#ff7f0e"/>
       <curve name="/vehicle1/control/terms/e_v_y" color="#9467bd"/>
       <curve name="/vehicle1/control/terms/e_v_z" color="#7f7f7f"/>
       <curve name="/vehicle2/control/terms/e_v_x" color="#2ca02c"/>
       <curve name="/vehicle2/control/terms/e_v_y" color="#8c564b"/>
       <curve name="/vehicle2/control/terms/e_v_z" color="#bcbd22"/>
       <curve name="/vehicle3/control/terms/e_v_x" color="#d62728"/>
       <curve name="/vehicle3/control/terms/e_v_y" color="#e377c2"/>
       <curve name="/vehicle3/control/terms/e_v_z" color="#17becf"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="collision" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="collision term u_c [m/s^2, NED]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle2/control/terms/u_c_x" color="#2ca02c"/>
       <curve name="/vehicle2/control/terms/u_c_y" color="#8c564b"/>
       <curve name="/vehicle2/control/terms/u_c_z" color="#bcbd22"/>
       <curve name="/vehicle3/control/terms/u_c_x" color="#d62728"/>
       <curve name="/vehicle3/control/terms/u_c_y" color="#e377c2"/>
       <curve name="/vehicle3/control/terms/u_c_z" color="#17becf"/>
      </plot>
     </DockArea>
     <DockArea name="smallest neighbour distance [m] (the term acts below r + eps1)">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle2/control/terms/min_distance" color="#2ca02c"/>
       <curve name="/vehicle3/control/terms/min_distance" color="#d62728"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="phase" containers="1">
   <Container>
    <DockSplitter orientation="-" count="1" sizes="1.000000">
     <DockArea name="mission phase (0 WAIT_LINK, 1 PRESTREAM, 2 ARMING, 3 TAKEOFF, 4 READY, 5 OFFBOARD, 6 FORMATION, 7 SAFE_HOLD, 8 LANDING, 9 EXTERNAL, 10 DONE, 11 FAILED)">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle1/control/terms/phase" color="#ff7f0e"/>
       <curve name="/vehicle2/control/terms/phase" color="#2ca02c"/>
       <curve name="/vehicle3/control/terms/phase" color="#d62728"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="motion capture" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="paths from above: x east, y north [m, world ENU]">
      <plot style="Lines" mode="XYPlot" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle1/mocap/pose/pose/position/[x;y]" color="#ff7f0e" curve_x="/vehicle1/mocap/pose/pose/position/x" curve_y="/vehicle1/mocap/pose/pose/position/y"/>
       <curve name="/vehicle2/mocap/pose/pose/position/[x;y]" color="#2ca02c" curve_x="/vehicle2/mocap/pose/pose/position/x" curve_y="/vehicle2/mocap/pose/pose/position/y"/>
       <curve name="/vehicle3/mocap/pose/pose/position/[x;y]" color="#d62728" curve_x="/vehicle3/mocap/pose/pose/position/x" curve_y="/vehicle3/mocap/pose/pose/position/y"/>
      </plot>
     </DockArea>
     <DockArea name="altitude z up [m, world ENU]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/vehicle1/mocap/pose/pose/position/z" color="#ff7f0e"/>
       <curve name="/vehicle2/mocap/pose/pose/position/z" color="#2ca02c"/>
       <curve name="/vehicle3/mocap/pose/pose/position/z" color="#d62728"/>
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
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="false"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="500"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/formation/markers;/vehicle1/control/terms;/vehicle1/mocap/pose;/vehicle1/mocap/twist;/vehicle1/state;/vehicle2/control/terms;/vehicle2/mocap/pose;/vehicle2/mocap/twist;/vehicle2/state;/vehicle3/control/terms;/vehicle3/mocap/pose;/vehicle3/mocap/twist;/vehicle3/state"/>
  </plugin>
 </Plugins>
 <customMathEquations/>
 <snippets/>
</root>

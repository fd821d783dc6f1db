<?xml version='1.0' encoding='UTF-8'?>
<!-- legged-mcl: a PlotJuggler layout for a robot's telemetry (docs/telemetry.md, "PlotJuggler").
     Streaming -> ZMQ Subscriber: tcp://ROBOT:5556, protocol msgpack, topics "pose;stats"
     (two-part framing: use the payload's `t` as the timestamp field); then File -> Load layout. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="legged-mcl">
   <Container>
    <DockSplitter count="4" orientation="-" sizes="0.25;0.25;0.25;0.25">
     <DockArea name="pose (m, rad)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range top="1" bottom="-1" left="0" right="1"/>
       <limitY/>
       <curve name="pose/x" color="#1f77b4"/>
       <curve name="pose/y" color="#ff7f0e"/>
       <curve name="pose/theta" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="position error (m)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range top="1" bottom="0" left="0" right="1"/>
       <limitY/>
       <curve name="pose/error" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="confidence">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range top="1" bottom="0" left="0" right="1"/>
       <limitY/>
       <curve name="pose/confidence" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="cycle time (ms)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range top="10" bottom="0" left="0" right="1"/>
       <limitY/>
       <curve name="stats/total_ms_median" color="#17becf"/>
       <curve name="stats/total_ms_p99" color="#9467bd"/>
       <curve name="stats/filter_ms_median" color="#1f77b4"/>
       <curve name="stats/vision_ms_median" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <previouslyLoaded_Streamer name="ZMQ Subscriber"/>
</root>

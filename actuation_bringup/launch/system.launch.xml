<!-- The whole system, as system.launch.py (same arguments, same nodes):
       ros2 launch actuation_bringup system.launch.xml scenario:=sine controller:=robust record:=true bag:=bags_out/b
     The run starts by itself once every node is connected (sim.autostart); Ctrl-C stops every node. -->
<launch>
  <arg name="scenario" default="square" description="square | sine | step (a parameter file in share/actuation_core/config/scenarios)"/>
  <arg name="controller" default="pid" description="pid | integrated_fuzzy | robust"/>
  <arg name="pacing" default="fast" description="fast | realtime"/>
  <arg name="duration" default="5.0" description="simulated time of the run [s]"/>
  <arg name="params_file" default="$(find-pkg-share actuation_core)/config/system.yaml" description="ROS 2 parameter file of every node (default: Table 5 of the paper)"/>
  <arg name="autostart" default="true" description="start the run once every node is connected (false: wait for /sim/start)"/>
  <arg name="record" default="false" description="true: record every topic with the recorder"/>
  <arg name="bag" default="bags_out/launch" description="bag directory the recorder creates (must not exist)"/>
  <arg name="fcc" default="false" description="true: the example FCC emulator sends the demand on /fcc/demand"/>
  <arg name="fcc_profile" default="$(find-pkg-share actuation_bringup)/config/fcc_profile.yaml" description="demand profile of the FCC emulator"/>

  <node pkg="surface_plant" exec="surface_plant" name="surface_plant" output="screen">
    <param from="$(var params_file)"/>
    <param from="$(find-pkg-share actuation_core)/config/scenarios/$(var scenario).yaml"/>
    <param name="sim.duration" value="$(var duration)" type="float"/>
    <param name="sim.pacing" value="$(var pacing)"/>
    <param name="sim.autostart" value="$(var autostart)" type="bool"/>
  </node>
  <node pkg="ha_plant" exec="ha_plant" name="ha_plant" output="screen">
    <param from="$(var params_file)"/>
  </node>
  <node pkg="eha_plant" exec="eha_plant" name="eha_plant" output="screen">
    <param from="$(var params_file)"/>
  </node>
  <node pkg="sync_controller" exec="sync_controller" name="sync_controller" output="screen" unless="$(var fcc)">
    <param from="$(var params_file)"/>
    <param from="$(find-pkg-share actuation_core)/config/scenarios/$(var scenario).yaml"/>
    <param name="controller" value="$(var controller)"/>
  </node>
  <node pkg="sync_controller" exec="sync_controller" name="sync_controller" output="screen" if="$(var fcc)">
    <param from="$(var params_file)"/>
    <param from="$(find-pkg-share actuation_core)/config/scenarios/$(var scenario).yaml"/>
    <param name="controller" value="$(var controller)"/>
    <param name="demand.source" value="topic"/>
  </node>
  <node pkg="bags" exec="recorder" name="recorder" output="screen" if="$(var record)">
    <param name="output" value="$(var bag)"/>
  </node>
  <node pkg="actuation_bringup" exec="fcc_emulator" name="fcc_emulator" output="screen" if="$(var fcc)">
    <param name="profile" value="$(var fcc_profile)"/>
    <param name="use_sim_time" value="true"/>
  </node>
</launch>

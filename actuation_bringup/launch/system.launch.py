"""The whole system: surface_plant (simulation master), ha_plant, eha_plant, sync_controller, and on request
the recorder and the example FCC emulator, each its own process.

    ros2 launch actuation_bringup system.launch.py scenario:=sine controller:=integrated_fuzzy \\
        duration:=5.0 pacing:=realtime record:=true bag:=bags_out/sine_fuzzy

The run starts by itself once every node is connected (``sim.autostart``) and the system stays up after
the run (inspect it with ``ros2 topic``/``ros2 param``); Ctrl-C stops every node within 2 s. The same
system as ``system.launch.xml``.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

#: (name, default, description) of every launch argument; the XML file declares the same
ARGUMENTS = (
    ("scenario", "square", "square | sine | step (a parameter file in share/actuation_core/config/scenarios)"),
    ("controller", "pid", "pid | integrated_fuzzy | robust"),
    ("pacing", "fast", "fast | realtime"),
    ("duration", "5.0", "simulated time of the run [s]"),
    ("params_file", PathJoinSubstitution([FindPackageShare("actuation_core"), "config", "system.yaml"]),
     "ROS 2 parameter file of every node (default: Table 5 of the paper)"),
    ("autostart", "true", "start the run once every node is connected (false: wait for /sim/start)"),
    ("record", "false", "true: record every topic with the recorder"),
    ("bag", "bags_out/launch", "bag directory the recorder creates (must not exist)"),
    ("fcc", "false", "true: the example FCC emulator sends the demand on /fcc/demand"),
    ("fcc_profile", PathJoinSubstitution([FindPackageShare("actuation_bringup"), "config", "fcc_profile.yaml"]),
     "demand profile of the FCC emulator"),
)


def generate_launch_description():
    var = {name: LaunchConfiguration(name) for name, _, _ in ARGUMENTS}
    params = var["params_file"]
    # a list of substitutions is a parameter file's path: share/actuation_core/config/scenarios/<scenario>.yaml
    scenario = [FindPackageShare("actuation_core"), "/config/scenarios/", var["scenario"], ".yaml"]
    # only the FCC emulator runs on /clock (use_sim_time): the other nodes take time from the messages' stamps
    controller = {"controller": var["controller"]}
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in ARGUMENTS),
        Node(package="surface_plant", executable="surface_plant", name="surface_plant", output="screen",
             parameters=[params, scenario, {"sim.duration": ParameterValue(var["duration"], value_type=float),
                                            "sim.pacing": var["pacing"],
                                            "sim.autostart": ParameterValue(var["autostart"], value_type=bool)}]),
        Node(package="ha_plant", executable="ha_plant", name="ha_plant", output="screen",
             parameters=[params]),
        Node(package="eha_plant", executable="eha_plant", name="eha_plant", output="screen",
             parameters=[params]),
        Node(package="sync_controller", executable="sync_controller", name="sync_controller", output="screen",
             parameters=[params, scenario, controller], condition=UnlessCondition(var["fcc"])),
        Node(package="sync_controller", executable="sync_controller", name="sync_controller", output="screen",
             parameters=[params, scenario, controller, {"demand.source": "topic"}], condition=IfCondition(var["fcc"])),
        Node(package="bags", executable="recorder", name="recorder", output="screen",
             parameters=[{"output": var["bag"]}], condition=IfCondition(var["record"])),
        Node(package="actuation_bringup", executable="fcc_emulator", name="fcc_emulator", output="screen",
             parameters=[{"profile": var["fcc_profile"], "use_sim_time": True}], condition=IfCondition(var["fcc"])),
    ])

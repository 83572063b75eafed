"""ros2 launch dh_tracker_bringup tracker.launch.py [clock_mode:=realtime] [use_sim_hardware:=false]
                                                    [layout:=sim_hardware]

Starts the nodes of dh_tracker_bringup.graph_description.GRAPH with the installed params
files, one process per node or grouped in containers as the layout says
(graph_description.LAYOUTS). With use_sim_hardware:=false the simulated instrument and
stage are left out, for real drivers that provide photon_scan and stage/state.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dh_tracker_bringup.graph_description import DEFAULT_LAYOUT, LAYOUTS, params_files, processes


def _nodes(context):
    mode = LaunchConfiguration("clock_mode").perform(context)
    sim = LaunchConfiguration("use_sim_hardware").perform(context).lower() in ("true", "1")
    extra = LaunchConfiguration("params_file").perform(context)
    layout = LaunchConfiguration("layout").perform(context)
    files = params_files(mode) + ([extra] if extra else [])
    # A container hosts several nodes under their own names: no name remapping for it.
    return [
        Node(package=proc.package, executable=proc.executable, name=proc.remap_node_name,
             arguments=proc.arguments, parameters=files, output="screen",
             prefix=" ".join(proc.prefix) or None)
        for proc in processes(layout, sim_hardware=sim)
    ]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("clock_mode", default_value="lockstep",
                              description="lockstep (deterministic) or realtime (2 kHz timers)"),
        DeclareLaunchArgument("use_sim_hardware", default_value="true",
                              description="start the simulated instrument and stage"),
        DeclareLaunchArgument("layout", default_value=DEFAULT_LAYOUT,
                              description="which nodes share a process: "
                                          + ", ".join(LAYOUTS)),
        DeclareLaunchArgument("params_file", default_value="",
                              description="extra params file loaded after the defaults"),
        OpaqueFunction(function=_nodes),
    ])

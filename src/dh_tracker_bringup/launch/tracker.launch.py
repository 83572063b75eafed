"""ros2 launch dh_tracker_bringup tracker.launch.py [clock_mode:=realtime] [use_sim_hardware:=false]
                                                    [layout:=sim_hardware] [realtime_priority:=80]

Starts the nodes of dh_tracker_bringup.graph_description.GRAPH with the installed params
files, one process per node or grouped in containers as the layout says
(graph_description.LAYOUTS). With use_sim_hardware:=false the simulated instrument and
stage are left out, for real drivers that provide photon_scan and stage/state.
realtime_priority is the SCHED_FIFO priority of the loop's processes (auto: 80 in real
time, 0 in lockstep; 0: normal scheduling; one warning and normal scheduling where the
system does not permit it).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dh_tracker_bringup.graph_description import (
    DEFAULT_LAYOUT,
    LAYOUTS,
    params_files,
    process_env,
    processes,
    realtime_priority,
)


def _nodes(context):
    mode = LaunchConfiguration("clock_mode").perform(context)
    sim = LaunchConfiguration("use_sim_hardware").perform(context).lower() in ("true", "1")
    extra = LaunchConfiguration("params_file").perform(context)
    layout = LaunchConfiguration("layout").perform(context)
    files = params_files(mode) + ([extra] if extra else [])
    priority = realtime_priority(mode, LaunchConfiguration("realtime_priority").perform(context))
    # A container hosts several nodes under their own names: no name remapping for it.
    return [
        Node(package=proc.package, executable=proc.executable, name=proc.remap_node_name,
             arguments=proc.arguments, parameters=files, output="screen",
             prefix=(" ".join(proc.prefix) or None) if priority == 0 else None,
             additional_env=process_env(proc, priority))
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
        DeclareLaunchArgument("realtime_priority", default_value="auto",
                              description="SCHED_FIFO priority of the loop processes "
                                          "(auto: 80 in realtime, 0 in lockstep; 0: off)"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="extra params file loaded after the defaults"),
        OpaqueFunction(function=_nodes),
    ])

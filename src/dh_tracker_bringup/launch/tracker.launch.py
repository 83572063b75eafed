"""ros2 launch dh_tracker_bringup tracker.launch.py [clock_mode:=realtime] [use_sim_hardware:=false]
                                                    [layout:=sim_hardware] [params_file:=FILE]
                                                    [realtime_priority:=80]
                                                    [loop_delay_scans:=1]

Starts the nodes of dh_tracker_bringup.graph_description.GRAPH with the installed params
files, one process per node or grouped in containers as the layout says
(graph_description.LAYOUTS). With use_sim_hardware:=false the simulated instrument and
stage are left out, for real drivers that provide photon_scan and stage/state.

Like the ``graph`` command, the launch ends when the process holding the instrument exits
(it does after its last episode with ``shutdown_when_done``, the default): an OnProcessExit
handler emits launch's Shutdown event, which stops the other nodes with SIGINT. The params
files are checked first: a YAML error or a parameter a node does not declare stops the
launch with one line naming the file, line and the closest declared name.

realtime_priority is the SCHED_FIFO priority of the loop's processes (auto: 80 in real
time, 0 in lockstep; 0: normal scheduling; one warning and normal scheduling where the
system does not permit it). loop_delay_scans is the loop's declared delay m (the command
answering scan k acts on scan k + 1 + m; auto: the layout's measured delay in real time,
0 in lockstep), as ``graph --loop-delay-scans``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dh_tracker_bringup.graph_description import (
    DEFAULT_LAYOUT,
    LAYOUTS,
    check_graph_params,
    loop_delay_file,
    loop_delay_scans,
    params_files,
    process_env,
    processes,
    realtime_priority,
)


def _on_instrument_exit(event, context):
    code = event.returncode
    reason = ("the instrument finished its episodes" if code == 0
              else f"the instrument exited with code {code}")
    return [EmitEvent(event=Shutdown(reason=reason))]


def _nodes(context):
    mode = LaunchConfiguration("clock_mode").perform(context)
    sim = LaunchConfiguration("use_sim_hardware").perform(context).lower() in ("true", "1")
    extra = LaunchConfiguration("params_file").perform(context)
    layout = LaunchConfiguration("layout").perform(context)
    delay = loop_delay_scans(mode, layout, LaunchConfiguration("loop_delay_scans").perform(context))
    files = params_files(mode) + [loop_delay_file(delay)] + ([extra] if extra else [])
    procs = processes(layout, sim_hardware=sim)
    problem = check_graph_params(files, [n for p in procs for n in p.nodes])
    if problem:
        raise RuntimeError(problem)
    priority = realtime_priority(mode, LaunchConfiguration("realtime_priority").perform(context))
    actions = []
    for proc in procs:
        # A container hosts several nodes under their own names: no name remapping for it.
        node = Node(package=proc.package, executable=proc.executable,
                    name=proc.remap_node_name, arguments=proc.arguments, parameters=files,
                    output="screen",
                    prefix=(" ".join(proc.prefix) or None) if priority == 0 else None,
                    additional_env=process_env(proc, priority))
        actions.append(node)
        if any(n.name == "instrument" for n in proc.nodes):
            actions.append(RegisterEventHandler(OnProcessExit(target_action=node,
                                                              on_exit=_on_instrument_exit)))
    return actions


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
        DeclareLaunchArgument("loop_delay_scans", default_value="auto",
                              description="the loop's declared delay m, scans (auto: the "
                                          "layout's measured delay in realtime, 0 in lockstep)"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="extra params file loaded after the defaults"),
        OpaqueFunction(function=_nodes),
    ])

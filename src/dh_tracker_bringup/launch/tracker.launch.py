"""ros2 launch dh_tracker_bringup tracker.launch.py [clock_mode:=realtime] [use_sim_hardware:=false]
                                                    [layout:=separate] [params_file:=FILE]
                                                    [realtime_priority:=80]
                                                    [loop_delay_scans:=1] [estimator:=ml]
                                                    [diffusion_um2_per_s:=5]
                                                    [viewer:=true] [foxglove_port:=8765]

Starts the nodes of dh_tracker_bringup.graph_description.GRAPH with the installed params
files, one process per node or grouped in containers as the layout says
(graph_description.LAYOUTS; the default, auto, is sim_hardware in real time and separate
in lockstep, as the graph command's). With use_sim_hardware:=false the simulated
instrument and stage are left out, for real drivers that provide photon_scan and
stage/state.

Like the ``graph`` command, the launch ends when the process holding the instrument exits
(it does after its last episode with ``shutdown_when_done``, the default, once the
supervisor has published that episode's result): an OnProcessExit handler emits launch's
Shutdown event, which stops the other nodes with SIGINT. The params
files are checked first: a YAML error or a parameter a node does not declare stops the
launch with one line naming the file, line and the closest declared name.

realtime_priority is the SCHED_FIFO priority of the loop's processes (auto: 80 in real
time, 0 in lockstep; 0: normal scheduling; one warning and normal scheduling where the
system does not permit it). loop_delay_scans is the loop's declared delay m (the command
answering scan k acts on scan k + 1 + m; auto: the layout's measured delay in real time,
0 in lockstep), as ``graph --loop-delay-scans``; estimator and diffusion_um2_per_s as
``graph --estimator`` and ``--diffusion-um2-per-s`` (the same params files).

viewer:=true also starts the live view (tracker_viewer, and sim_viewer with the simulated
hardware: visualization_msgs/MarkerArray on viewer/*, each in its own process at nice 10,
off the loop); foxglove_port:=PORT also serves it to Foxglove on ws://127.0.0.1:PORT (and
implies viewer:=true). docs/visualisation.md.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dh_tracker_bringup.graph_description import (
    FOXGLOVE,
    LAYOUTS,
    ProcessSpec,
    check_graph_params,
    instrument_waits,
    params_file,
    params_files,
    process_env,
    processes,
    realtime_priority,
    resolve_layout,
    selection_files,
    viewer_processes,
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
    layout = resolve_layout(mode, LaunchConfiguration("layout").perform(context))
    d = LaunchConfiguration("diffusion_um2_per_s").perform(context).strip()
    files = params_files(mode) + selection_files(
        mode, layout, loop_delay=LaunchConfiguration("loop_delay_scans").perform(context),
        estimator=LaunchConfiguration("estimator").perform(context),
        diffusion_um2_per_s=float(d) if d else None) + ([extra] if extra else [])
    procs = processes(layout, sim_hardware=sim)
    files, view_procs = _live_view(context, sim, files)
    problem = check_graph_params(files, [n for p in procs + view_procs for n in p.nodes])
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
    for proc in view_procs:
        actions.append(Node(package=proc.package, executable=proc.executable,
                            name=proc.remap_node_name, arguments=proc.arguments,
                            parameters=files, output="screen", prefix=" ".join(proc.prefix),
                            additional_env=process_env(proc, priority)))
    return actions


def _live_view(context, sim, files):
    """The params files and the processes of the live view (none unless asked for)."""
    viewer = LaunchConfiguration("viewer").perform(context).lower() in ("true", "1")
    port = LaunchConfiguration("foxglove_port").perform(context).strip()
    if not (viewer or port):
        return files, []
    overrides = {}
    if sim:
        # the viewers also read photon_scan or loop/timing: the instrument waits for them
        mode = LaunchConfiguration("clock_mode").perform(context)
        overrides["instrument"] = instrument_waits(mode, viewers=True)
    if port:
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise RuntimeError(f"foxglove_port = {port!r}; expected a port 0-65535")
        overrides["foxglove"] = {"port": int(port)}
    path = params_file(overrides)       # one file per content: launches do not pile up
    procs = viewer_processes(sim) + ([ProcessSpec((FOXGLOVE,))] if port else [])
    return files + [path], procs


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("clock_mode", default_value="lockstep",
                              description="lockstep (deterministic) or realtime (2 kHz timers)"),
        DeclareLaunchArgument("use_sim_hardware", default_value="true",
                              description="start the simulated instrument and stage"),
        DeclareLaunchArgument("layout", default_value="auto",
                              description="which nodes share a process: auto ("
                                          "sim_hardware in realtime, separate in lockstep), "
                                          + ", ".join(LAYOUTS)),
        DeclareLaunchArgument("realtime_priority", default_value="auto",
                              description="SCHED_FIFO priority of the loop processes "
                                          "(auto: 80 in realtime, 0 in lockstep; 0: off)"),
        DeclareLaunchArgument("loop_delay_scans", default_value="auto",
                              description="the loop's declared delay m, scans (auto: the "
                                          "layout's measured delay in realtime, 0 in lockstep)"),
        DeclareLaunchArgument("estimator", default_value="auto",
                              description="halves (the paper's), ml, or auto (ml in realtime, "
                                          "halves in lockstep); tuned settings where shipped"),
        DeclareLaunchArgument("diffusion_um2_per_s", default_value="",
                              description="D, um^2/s (empty: the params files'); picks the "
                                          "tuned settings of the nearest shipped D"),
        DeclareLaunchArgument("viewer", default_value="false",
                              description="also start the live view (viewer/* markers)"),
        DeclareLaunchArgument("foxglove_port", default_value="",
                              description="serve the live view to Foxglove on "
                                          "ws://127.0.0.1:PORT (empty: off)"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="extra params file loaded after the defaults"),
        OpaqueFunction(function=_nodes),
    ])

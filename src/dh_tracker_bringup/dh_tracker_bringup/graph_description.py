"""The tracker graph, described once: read by the launch file and by the graph command.

``hardware`` nodes are the instrument side of the hardware contract; with
``use_sim_hardware`` false they are left out and real drivers provide their topics.

A *layout* (:data:`LAYOUTS`) says which nodes share a process: ``separate`` runs
each node in its own process; ``sim_hardware`` runs the simulated instrument and stage in
one container process (on real hardware the photon counter and galvo are one box too), so
the stage/state hop stays inside the process; ``tracker_apart`` also puts the supervisor
(sim-only, it only listens) into that process, so the tracker, the one node that is the
same on real hardware, is the only other process and a scan crosses processes only twice
(photon_scan out, stage/command back); ``single`` runs all four nodes in one process (the
fastest lockstep simulation). The nodes stay separate nodes with their own
names and parameters in every layout. ``auto`` (:func:`resolve_layout`, the default of the
graph command and the launch file) is ``sim_hardware`` in real time and ``separate`` in
lockstep. bench/bench_graph.py measures them.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "AUTO_LAYOUT",
    "BLAS_THREADS_VARIABLE",
    "CLOCK_MODES",
    "DEFAULT_LAYOUT",
    "DEFAULT_REALTIME_PRIORITY",
    "FOXGLOVE",
    "GRAPH",
    "LAYOUTS",
    "RECORDER",
    "VIEWERS",
    "NodeSpec",
    "ProcessSpec",
    "check_graph_params",
    "config_dir",
    "declared_parameters",
    "instrument_waits",
    "loop_delay_file",
    "loop_delay_scans",
    "params_file",
    "params_files",
    "process_env",
    "processes",
    "realtime_priority",
    "resolve_estimator",
    "resolve_layout",
    "selection_files",
    "tuned_params_file",
    "viewer_processes",
]

CLOCK_MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: ``ros2 run <package> <executable>`` named ``name``."""

    package: str
    executable: str
    name: str
    hardware: bool = False
    #: niceness of its process: the supervisor only listens, so it yields the CPU to the
    #: loop's nodes (on 2 cores its wake-ups otherwise delay the tracker and stage)
    nice: int = 0
    #: on the scan -> command -> state loop: runs SCHED_FIFO in real time (realtime_priority)
    loop: bool = True


GRAPH = (
    NodeSpec("dh_tracker_sim", "instrument", "instrument", hardware=True),
    NodeSpec("dh_tracker_sim", "stage", "stage", hardware=True),
    NodeSpec("dh_tracker_control", "tracker", "tracker"),
    NodeSpec("dh_tracker_sim", "supervisor", "supervisor", nice=10, loop=False),
)

#: SCHED_FIFO priority of the loop's processes in real time unless told otherwise
#: (``graph --realtime-priority``, launch ``realtime_priority:=``); 0 in lockstep
DEFAULT_REALTIME_PRIORITY = 80


def _is_auto(requested: object) -> bool:
    """Whether a choice asks for its default: None, '' or ``auto``."""
    return requested is None or str(requested).strip() in ("", "auto")


def realtime_priority(clock_mode: str, requested: str | int | None = None) -> int:
    """The SCHED_FIFO priority of the loop processes: ``requested`` (an int, or ``auto`` /
    None / '' for the default: DEFAULT_REALTIME_PRIORITY in real time, 0 in lockstep).

    Raises:
        ValueError: for a priority outside 0-99 or text that is not a number.
    """
    if _is_auto(requested):
        return DEFAULT_REALTIME_PRIORITY if clock_mode == "realtime" else 0
    value = int(requested)
    if not 0 <= value <= 99:
        raise ValueError(f"realtime_priority = {value}; expected 0 (off) to 99")
    return value


#: SCHED_FIFO priority of a process off the loop (the supervisor) while the loop is FIFO
OFF_LOOP_PRIORITY = 0


#: numpy's OpenBLAS starts a thread per core when numpy is imported and spins it for a while;
#: no node does more linear algebra than a 3 x 3 inverse, so a node process gets one
#: (unless the environment says otherwise): ~0.1 s less CPU at every process start
#: (docs/performance.md), time a lockstep graph's other processes or a real-time loop get
BLAS_THREADS_VARIABLE = "OPENBLAS_NUM_THREADS"


def process_env(proc: ProcessSpec, priority: int) -> dict[str, str]:
    """Environment additions of a process: its SCHED_FIFO priority (read by
    dh_tracker_common.realtime before rclpy.init) and one BLAS thread
    (:data:`BLAS_THREADS_VARIABLE`, kept where the environment sets it). A loop process
    gets ``priority``; one off the loop (the supervisor) runs with normal scheduling: every
    SCHED_FIFO process counts against the kernel's real-time budget (sched_rt_runtime_us,
    95 % of each second), and with the supervisor too the graph's FIFO share reached it, so
    the kernel throttled all of them for the rest of the second (50 ms stalls,
    docs/performance.md)."""
    return {"DH_TRACKER_REALTIME_PRIORITY": str(priority if proc.loop or priority <= 0
                                                else OFF_LOOP_PRIORITY),
            BLAS_THREADS_VARIABLE: os.environ.get(BLAS_THREADS_VARIABLE, "1")}


#: the optional bag recorder (``graph --record DIR``); not part of the launch file's graph
RECORDER = NodeSpec("dh_tracker_bag", "recorder", "recorder")

#: the optional live view (``graph --viewer``, launch ``viewer:=true``): off the loop, each
#: in a process of its own at nice 10, so on a busy machine the loop's processes win the
#: CPU; the tracker side needs no simulator (it also watches a hardware run)
VIEWERS = (
    NodeSpec("dh_tracker_control", "tracker_viewer", "tracker_viewer", nice=10, loop=False),
    NodeSpec("dh_tracker_sim", "sim_viewer", "sim_viewer", hardware=True, nice=10,
             loop=False),
)
#: the optional Foxglove WebSocket server (``graph --foxglove [PORT]``, launch ``foxglove:=``)
FOXGLOVE = NodeSpec("dh_tracker_bag", "foxglove", "foxglove", nice=10, loop=False)


@dataclass(frozen=True)
class ProcessSpec:
    """One process of a layout: a node's own executable, or a container of several."""

    nodes: tuple[NodeSpec, ...]

    @property
    def name(self) -> str:
        return "+".join(n.name for n in self.nodes)

    @property
    def package(self) -> str:
        return self.nodes[0].package if len(self.nodes) == 1 else "dh_tracker_bringup"

    @property
    def executable(self) -> str:
        return self.nodes[0].executable if len(self.nodes) == 1 else "container"

    @property
    def arguments(self) -> list[str]:
        """Arguments before ``--ros-args``: the container's node names."""
        return [] if len(self.nodes) == 1 else [n.name for n in self.nodes]

    @property
    def loop(self) -> bool:
        """Whether a node of the loop runs in it (it then gets the real-time priority)."""
        return any(n.loop for n in self.nodes)

    @property
    def nice(self) -> int:
        """Niceness of the process: that of its most urgent node."""
        return min(n.nice for n in self.nodes)

    @property
    def prefix(self) -> list[str]:
        """Command prefix that sets the niceness (``nice -n N``), empty for 0."""
        return ["nice", "-n", str(self.nice)] if self.nice else []

    @property
    def remap_node_name(self) -> str | None:
        """The ``__node`` remapping of a single-node process (a container has none)."""
        return self.nodes[0].name if len(self.nodes) == 1 else None


_BY_NAME = {spec.name: spec for spec in GRAPH}

#: which nodes share a process, per layout (names of GRAPH's nodes)
LAYOUTS: dict[str, tuple[tuple[str, ...], ...]] = {
    "separate": tuple((spec.name,) for spec in GRAPH),
    "sim_hardware": (("instrument", "stage"), ("tracker",), ("supervisor",)),
    "tracker_apart": (("instrument", "stage", "supervisor"), ("tracker",)),
    "single": (("instrument", "stage", "tracker", "supervisor"),),
}
DEFAULT_LAYOUT = "separate"
#: the layout per clock mode for ``layout`` auto: in real time the simulated instrument and
#: stage share a process, as a photon counter and its galvo share one driver on real
#: hardware, beside the tracker's own process (one loop hop fewer between processes: on the
#: 2-core machine it held the particle in more plain real-time runs than ``separate``,
#: docs/performance.md); in lockstep every node in its own process, every hop on the wire
AUTO_LAYOUT = {"realtime": "sim_hardware", "lockstep": DEFAULT_LAYOUT}

#: the loop's declared delay m in real time, per layout (the command answering scan k acts
#: on scan k + 1 + m): the round trip scan -> command -> state, measured on the 2-core
#: machine (docs/performance.md), takes longer than one period in every layout for a part
#: of the scans (p50 ~570 us in ``separate``, ~410 us in ``sim_hardware``, p99 ~560 us in
#: ``single``), so m = 1: the state must arrive within two periods of its scan's due time
RT_LOOP_DELAY_SCANS = {"separate": 1, "sim_hardware": 1, "tracker_apart": 1, "single": 1}


def resolve_layout(clock_mode: str, requested: str | None = None) -> str:
    """A layout of :data:`LAYOUTS`; ``auto`` / None / '': AUTO_LAYOUT of the clock mode.

    Raises:
        ValueError: for another name.
    """
    if _is_auto(requested):
        return AUTO_LAYOUT[clock_mode]
    if requested not in LAYOUTS:
        raise ValueError(f"layout = {requested!r}; expected auto, {', '.join(LAYOUTS)}")
    return str(requested)


def loop_delay_scans(clock_mode: str, layout: str = DEFAULT_LAYOUT,
                     requested: str | int | None = None) -> int:
    """The loop's declared delay m: ``requested`` (an int, or ``auto`` / None / '' for the
    default: the layout's measured real-time delay in real time, 0 in lockstep: the paper's
    undelayed loop; lockstep with the real-time m is the real-time episode's twin).

    Raises:
        ValueError: for a delay below 0 or text that is not a number.
    """
    if _is_auto(requested):
        return RT_LOOP_DELAY_SCANS.get(layout, 1) if clock_mode == "realtime" else 0
    value = int(requested)
    if not 0 <= value <= 10_000:
        raise ValueError(f"loop_delay_scans = {value}; expected 0 to 10000 scans")
    return value


def params_file(content: dict[str, dict[str, object]], directory: str | None = None) -> str:
    """A params file of ``{node: {parameter: value}}``, written once in the temporary
    folder (unless ``directory``) under a name made from its content: the same content,
    the same path (the graph command and the launch file give the nodes the same files)."""
    import hashlib
    import tempfile

    import yaml

    text = yaml.safe_dump({node: {"ros__parameters": params}
                           for node, params in content.items()}, sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = os.path.join(directory or tempfile.gettempdir(), f"dh_tracker_params_{digest}.yaml")
    try:
        with open(path) as f:
            if f.read() == text:
                return path
    except OSError:
        pass
    tmp = f"{path}.{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)
    return path


def loop_delay_file(m: int, directory: str | None = None) -> str:
    """A params file setting ``loop_delay_scans`` to m for the instrument (which measures
    by it) and the tracker (whose ml command predicts by it)."""
    return params_file({node: {"loop_delay_scans": int(m)} for node in ("instrument", "tracker")},
                       directory)


#: estimator-controller per clock mode for ``estimator`` auto: the ML filter in real time
#: (tuned for the real loop's delay, config/tuned/), the paper's in lockstep (its reference)
AUTO_ESTIMATOR = {"realtime": "ml", "lockstep": "halves"}
#: D (um^2/s) of the tuned settings shipped in config/tuned/<estimator>_m<m>_d<D>.yaml
TUNED_DIFFUSIONS = (1.0, 5.0, 10.0)


def resolve_estimator(clock_mode: str, requested: str | None = None) -> str:
    """``halves`` or ``ml``; ``auto`` / None / '': AUTO_ESTIMATOR of the clock mode.

    Raises:
        ValueError: for another name.
    """
    if _is_auto(requested):
        return AUTO_ESTIMATOR[clock_mode]
    if requested not in ("halves", "ml"):
        raise ValueError(f"estimator = {requested!r}; expected auto, halves or ml")
    return str(requested)


def tuned_params_file(estimator: str, m: int, d: float, directory: str | None = None
                      ) -> str | None:
    """The shipped tuned settings of an estimator at loop delay m for the shipped D nearest
    to ``d`` (config/tuned/<estimator>_m<m>_d<D>.yaml), or None where none is shipped."""
    nearest = min(TUNED_DIFFUSIONS, key=lambda t: abs(t - float(d)))
    path = os.path.join(directory or config_dir(), "tuned",
                        f"{estimator}_m{int(m)}_d{nearest:g}.yaml")
    return path if os.path.isfile(path) else None


def selection_files(clock_mode: str, layout: str = DEFAULT_LAYOUT, *,
                    loop_delay: str | int | None = None, estimator: str | None = None,
                    diffusion_um2_per_s: float | None = None,
                    directory: str | None = None) -> list[str]:
    """The params files that the graph command's and the launch file's choices add after
    the clock mode's: the loop delay and the estimator, the tuned settings for them and D
    (where shipped), and D itself (the instrument's and the ML filter's motion model).

    Raises:
        ValueError: naming a bad loop delay or estimator.
    """
    m = loop_delay_scans(clock_mode, layout, loop_delay)
    est = resolve_estimator(clock_mode, estimator)
    files = [params_file({"instrument": {"loop_delay_scans": m},
                          "tracker": {"loop_delay_scans": m, "estimator": est}})]
    d = 1.0 if diffusion_um2_per_s is None else float(diffusion_um2_per_s)
    tuned = tuned_params_file(est, m, d, directory)
    if tuned is not None:
        files.append(tuned)
    if diffusion_um2_per_s is not None or tuned is not None:
        files.append(params_file({"instrument": {"diffusion_um2_per_s": d},
                                  "tracker": {"ml_diffusion_um2_per_s": d}}))
    return files


def processes(layout: str = DEFAULT_LAYOUT, sim_hardware: bool = True) -> list[ProcessSpec]:
    """The processes of a layout; without ``sim_hardware`` the hardware nodes are left out.

    Raises:
        ValueError: for an unknown layout.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout = {layout!r}; expected one of {', '.join(LAYOUTS)}")
    out = []
    for group in LAYOUTS[layout]:
        nodes = tuple(_BY_NAME[n] for n in group if sim_hardware or not _BY_NAME[n].hardware)
        if nodes:
            out.append(ProcessSpec(nodes))
    return out


def viewer_processes(sim_hardware: bool = True) -> list[ProcessSpec]:
    """The viewers' processes: one per viewer, the ground-truth side only with the
    simulated hardware."""
    return [ProcessSpec((n,)) for n in VIEWERS if sim_hardware or not n.hardware]


def instrument_waits(clock_mode: str, *, recorder: bool = False, viewers: bool = False,
                     sim_hardware: bool = True) -> dict[str, int]:
    """The instrument's ``min_scan_subscribers`` and ``min_timing_subscribers`` for a graph,
    so that its first scan waits for every reader that needs the episode from scan 0.

    photon_scan: the tracker; in lockstep the supervisor; a recorder; with the viewers the
    tracker_viewer, and in lockstep the sim_viewer. loop/timing (real time): the
    supervisor and, with the viewers, the sim_viewer; in real time both take the scans'
    centres from there (``truth_from_seed``, config/realtime.yaml), and both need scan 0's
    (the particle's start)."""
    lockstep = clock_mode == "lockstep"
    sim_viewer = viewers and sim_hardware
    scans = 1 + int(lockstep) + int(recorder) + int(viewers) + int(sim_viewer and lockstep)
    timing = 0 if lockstep else 1 + int(sim_viewer)
    return {"min_scan_subscribers": scans, "min_timing_subscribers": timing}


def config_dir() -> str:
    """The installed config folder (share/dh_tracker_bringup/config)."""
    from ament_index_python.packages import get_package_share_directory

    return os.path.join(get_package_share_directory("dh_tracker_bringup"), "config")


def params_files(clock_mode: str, directory: str | None = None) -> list[str]:
    """The params files of a clock mode, in load order.

    Raises:
        ValueError: for an unknown clock mode.
    """
    if clock_mode not in CLOCK_MODES:
        raise ValueError(f"clock_mode = {clock_mode!r}; expected one of {', '.join(CLOCK_MODES)}")
    directory = directory or config_dir()
    files = [os.path.join(directory, "graph.yaml")]
    if clock_mode == "realtime":
        files.append(os.path.join(directory, "realtime.yaml"))
    return files


def declared_parameters(spec: NodeSpec) -> set[str]:
    """The parameters a graph node declares (its table, plus what rclpy declares itself)."""
    import importlib

    tables = {"instrument": ("dh_tracker_sim.instrument_node", "INSTRUMENT_PARAMS"),
              "stage": ("dh_tracker_sim.stage_node", "STAGE_PARAMS"),
              "tracker": ("dh_tracker_control.tracker_node", "TRACKER_PARAMS"),
              "supervisor": ("dh_tracker_sim.supervisor_node", "SUPERVISOR_PARAMS"),
              "recorder": ("dh_tracker_bag.recorder_node", "RECORDER_PARAMS"),
              "tracker_viewer": ("dh_tracker_control.viewer_node", "VIEWER_PARAMS"),
              "sim_viewer": ("dh_tracker_sim.viewer_node", "SIM_VIEWER_PARAMS"),
              "foxglove": ("dh_tracker_bag.foxglove_node", "FOXGLOVE_PARAMS")}
    module, table = tables[spec.name]
    names = {p.name for p in getattr(importlib.import_module(module), table)}
    return names | {"use_sim_time", "start_type_description_service"}


def check_graph_params(files: list[str], specs: Iterable[NodeSpec]) -> str | None:
    """One line describing the first problem of the params files for these nodes: a file
    that does not parse (file, line, problem) or an override a node does not declare."""
    from dh_tracker_common.core.params_files import (
        ParamsFileError,
        check_params_files,
        own_overrides,
        unknown_overrides_message,
    )

    try:
        parsed = check_params_files(files)
    except ParamsFileError as error:
        return f"invalid params file: {error}"
    for spec in specs:
        overrides = own_overrides(parsed, [], "/" + spec.name)
        message = unknown_overrides_message(spec.name, overrides, declared_parameters(spec))
        if message:
            return f"invalid parameters: {message}"
    return None

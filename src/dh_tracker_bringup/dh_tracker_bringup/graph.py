"""graph: start the tracker graph where ``ros2 launch`` is missing (the PyPI wheels).

Each node of :data:`~dh_tracker_bringup.graph_description.GRAPH` runs in its own process,
from its installed executable (what ``ros2 run`` would start), with the same params files
as the launch file; ``--layout`` groups nodes into container processes instead
(:data:`~dh_tracker_bringup.graph_description.LAYOUTS`). The command prints each
episode's result, stops the graph when the instrument has finished, stops everything
cleanly on Ctrl-C, and exits non-zero with a message naming the node if a node dies.

    graph --clock-mode lockstep --duration-s 10 --diffusion-um2-per-s 1
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from dh_tracker_sim.core.report import format_summary

from .graph_description import (
    CLOCK_MODES,
    FOXGLOVE,
    LAYOUTS,
    RECORDER,
    NodeSpec,
    ProcessSpec,
    check_graph_params,
    instrument_waits,
    params_files,
    process_env,
    processes,
    realtime_priority,
    resolve_layout,
    selection_files,
    viewer_processes,
)

__all__ = ["GraphProcess", "main", "node_command", "process_command", "stop_processes"]


def executable_path(spec: NodeSpec | ProcessSpec) -> str:
    """The installed executable of a node, as ``ros2 run`` finds it."""
    from ament_index_python.packages import get_package_prefix

    return os.path.join(get_package_prefix(spec.package), "lib", spec.package, spec.executable)


def node_command(spec: NodeSpec, files: list[str]) -> list[str]:
    """Command line of one node: executable, node name, params files in load order."""
    cmd = [executable_path(spec), "--ros-args", "-r", f"__node:={spec.name}"]
    for f in files:
        cmd += ["--params-file", f]
    return cmd


def process_command(proc: ProcessSpec, files: list[str], *, nice: bool = True) -> list[str]:
    """Command line of one process of a layout: a node's own command, or a container's,
    behind ``nice -n N`` for a process of lower priority (unless ``nice`` is false)."""
    prefix = proc.prefix if nice else []
    if proc.remap_node_name is not None:
        return prefix + node_command(proc.nodes[0], files)
    cmd = [*prefix, executable_path(proc), *proc.arguments, "--ros-args"]
    for f in files:
        cmd += ["--params-file", f]
    return cmd


def write_overrides(path: str, overrides: dict[str, dict[str, object]]) -> str:
    """Write ``{node: {param: value}}`` as a params file. (A node's section in a params
    file outranks ``-p`` on the command line, so overrides must be a later file.)"""
    import yaml

    with open(path, "w") as f:
        yaml.safe_dump({node: {"ros__parameters": params}
                        for node, params in overrides.items()}, f)
    return path


@dataclass
class GraphProcess:
    """The running processes of a graph."""

    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, cmd: list[str], env: dict[str, str] | None = None) -> None:
        self.procs[name] = subprocess.Popen(cmd, start_new_session=True,
                                            env=dict(os.environ, **env) if env else None)

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGINT every running node, then SIGKILL what has not exited after ``timeout_s``."""
        stop_processes(self.procs.values(), timeout_s)


def stop_processes(procs: Iterable[subprocess.Popen], timeout_s: float = 5.0) -> None:
    """SIGINT every process still running (nodes shut down cleanly on it), then SIGKILL
    those that have not exited ``timeout_s`` later."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="graph", description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="Options without a default here take the params files' values "
               "(config/graph.yaml: a 10 s episode, 1 episode, seed 0, D = 1 um^2/s).")
    parser.add_argument("--clock-mode", choices=CLOCK_MODES, default="lockstep",
                        help="lockstep: deterministic, as fast as the machine allows; "
                             "realtime: 2 kHz timers, as hardware")
    parser.add_argument("--layout", choices=("auto",) + tuple(LAYOUTS), default="auto",
                        help="which nodes share a process (separate: one process per node; "
                             "sim_hardware: instrument and stage in one; default auto: "
                             "sim_hardware in real time, separate in lockstep)")
    parser.add_argument("--params-file", action="append", default=[],
                        help="extra params file, loaded after the defaults (repeatable)")
    parser.add_argument("--duration-s", type=float, help="episode length, s")
    parser.add_argument("--episodes", type=int,
                        help="number of episodes (0: run episodes forever, until Ctrl-C)")
    parser.add_argument("--seed", type=int, help="seed of the first episode")
    parser.add_argument("--diffusion-um2-per-s", type=float, help="D, um^2/s")
    parser.add_argument("--no-sim-hardware", action="store_true",
                        help="leave out the simulated instrument and stage (real drivers)")
    parser.add_argument("--record", metavar="DIR",
                        help="also record into the rosbag2 MCAP bag DIR (dh_tracker_bag "
                             "recorder; the instrument waits for it): every topic in "
                             "lockstep; in real time every topic but the particle's ground "
                             "truth and the tracker's estimates (see --record-all)")
    parser.add_argument("--record-all", action="store_true",
                        help="real time: record the ground truth and the estimates too. Each "
                             "adds a publication per scan to a loop process and 2,000 "
                             "deliveries a second to the recorder, which a 2-core machine "
                             "does not have to spare (the ground truth follows from the "
                             "seed: the supervisor recomputes it)")
    parser.add_argument("--viewer", action="store_true",
                        help="also start the live view (tracker_viewer, sim_viewer: "
                             "visualization_msgs/MarkerArray on viewer/*, off the loop)")
    parser.add_argument("--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
                        help="serve the live view to Foxglove on ws://127.0.0.1:PORT "
                             "(default 8765; implies --viewer)")
    parser.add_argument("--plot", metavar="PNG",
                        help="at the end, draw the run (from the --record bag, or from a "
                             "temporary one) into this figure")
    parser.add_argument("--realtime-priority", default="auto", metavar="N",
                        help="SCHED_FIFO priority 1-99 of the loop's processes (instrument, "
                             "stage, tracker), 0: normal scheduling; default auto: "
                             "80 in real time, 0 in lockstep. Falls back to normal "
                             "scheduling with one warning where not permitted")
    parser.add_argument("--loop-delay-scans", default="auto", metavar="M",
                        help="the loop's declared delay m: the command answering scan k acts "
                             "on scan k + 1 + m (in real time a later command is a deadline "
                             "miss and the stage holds); default auto: the layout's measured "
                             "delay in real time (1), 0 in lockstep. Lockstep with the real-time "
                             "m is the real-time episode's twin")
    parser.add_argument("--estimator", default="auto", choices=("auto", "halves", "ml"),
                        help="estimator-controller: ml (the ML filter), halves (the paper's); "
                             "auto: ml in real time, halves in lockstep. With the real-time "
                             "loop delay (1) the settings tuned for it at the shipped D nearest "
                             "--diffusion-um2-per-s (1, 5, 10) are loaded (config/tuned/)")
    parser.add_argument("--timeout-s", type=float, default=0.0,
                        help="stop the graph after this wall time (0: no limit)")
    return parser.parse_args(argv)


def record_left_out(clock_mode: str, record_all: bool) -> tuple[str, ...]:
    """Topics ``--record`` leaves out: in real time, without ``--record-all``, the ground
    truth and the estimates (two more publications per scan in the loop's FIFO processes
    and 4,000 more deliveries a second to the recorder: with them a recorded real-time run
    on 2 cores lost the particle within 2-19 s; without them it held 20 s in 3 of 3 runs,
    docs/performance.md)."""
    if clock_mode == "lockstep" or record_all:
        return ()
    return ("/particle/ground_truth", "/tracker/estimate")


def recorder_overrides(output: str, clock_mode: str, sim_hardware: bool = True,
                       record_all: bool = False) -> dict[str, object]:
    """The recorder's parameters for ``graph --record``: the topics of
    :func:`record_left_out` excluded, and ``/photon_scan`` subscribed last, once every
    other topic of the episode is, so that every topic is recorded from scan 0 (the first
    scan waits for the recorder's photon_scan subscription)."""
    from dh_tracker_bag.recorder_node import DEFAULT_EXCLUDED  # (imports rclpy)

    left_out = record_left_out(clock_mode, record_all)
    first = ["/stage/command", "/tracker/estimate", "/episode/result"]
    if sim_hardware:
        first += ["/particle/ground_truth", "/episode/event", "/stage/state"]
        first += ["/clock"] if clock_mode == "lockstep" else []
    params: dict[str, object] = {
        "output": output, "subscribe_last": "/photon_scan",
        "subscribe_last_after": ",".join(t for t in first if t not in left_out)}
    if left_out:
        params["exclude_topics"] = ",".join(DEFAULT_EXCLUDED + left_out)
    return params


def exit_description(code: int) -> str:
    """``code 1`` or ``SIGKILL (signal 9)`` for a Popen return code."""
    if code < 0:
        try:
            return f"{signal.Signals(-code).name} (signal {-code})"
        except ValueError:
            return f"signal {-code}"
    return f"code {code}"


def main(argv: list[str] | None = None) -> int:
    """Run the graph; returns the process exit code."""
    args = _parse(argv)
    args.viewer = args.viewer or args.foxglove is not None
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        print(f"graph: --foxglove {args.foxglove}; expected a port 0-65535", file=sys.stderr)
        return 2
    try:
        priority = realtime_priority(args.clock_mode, args.realtime_priority)
    except ValueError as error:
        print(f"graph: --realtime-priority: {error}", file=sys.stderr)
        return 2
    args.layout = resolve_layout(args.clock_mode, args.layout)
    try:
        chosen = selection_files(args.clock_mode, args.layout, loop_delay=args.loop_delay_scans,
                                 estimator=args.estimator,
                                 diffusion_um2_per_s=args.diffusion_um2_per_s)
    except ValueError as error:
        print(f"graph: {error}", file=sys.stderr)
        return 2
    files = params_files(args.clock_mode) + chosen + args.params_file
    for f in files:
        if not os.path.isfile(f):
            print(f"graph: params file {f} does not exist", file=sys.stderr)
            return 2
    specs = [n for p in processes(args.layout, sim_hardware=not args.no_sim_hardware)
             for n in p.nodes] + ([RECORDER] if args.record else [])
    sim = not args.no_sim_hardware
    viewers = viewer_processes(sim) if args.viewer else []
    specs += [n for p in viewers for n in p.nodes] + (
        [FOXGLOVE] if args.foxglove is not None else [])
    problem = check_graph_params(files, specs)
    if problem:
        print(f"graph: {problem}", file=sys.stderr)
        return 2
    instrument = {k: v for k, v in (("episode_duration_s", args.duration_s),
                                    ("episodes", args.episodes), ("seed", args.seed))
                  if v is not None}
    plot_tmp = None
    if args.plot and not args.record:
        plot_tmp = tempfile.mkdtemp(prefix="dh_graph_plot_")
        args.record = os.path.join(plot_tmp, "run")
    if args.record:
        if os.path.exists(args.record):
            print(f"graph: --record {args.record} exists already; a bag is never overwritten",
                  file=sys.stderr)
            return 2
    if args.record or viewers:
        # The recorder and the viewers also read photon_scan or loop/timing from scan 0:
        # the first scan waits for them too.
        instrument.update(instrument_waits(args.clock_mode, recorder=bool(args.record),
                                           viewers=bool(viewers), sim_hardware=sim))
    overrides: dict[str, dict[str, object]] = {"instrument": instrument} if instrument else {}
    if args.foxglove is not None:
        overrides["foxglove"] = {"port": args.foxglove}
    rec_files = files + [os.path.join(os.path.dirname(files[0]), "recorder.yaml")]
    if args.record:
        overrides["recorder"] = recorder_overrides(
            os.path.abspath(args.record), args.clock_mode,
            sim_hardware=not args.no_sim_hardware, record_all=args.record_all)
    tmp = None                      # the overrides' folder, removed once the nodes ended
    if overrides:
        tmp = tempfile.mkdtemp(prefix="dh_graph_")
        extra = write_overrides(os.path.join(tmp, "overrides.yaml"), overrides)
        files, rec_files = files + [extra], rec_files + [extra]

    import rclpy

    from dh_tracker_common import topics
    from dh_tracker_common.dds import use_loopback_profile
    from dh_tracker_common.params import destroy_nodes

    use_loopback_profile()          # this process and the nodes it starts: loopback only
    from dh_tracker_msgs.msg import EpisodeResult

    rclpy.init(args=None)
    node = rclpy.create_node("graph_monitor")
    results: list[EpisodeResult] = []
    node.create_subscription(EpisodeResult, topics.EPISODE_RESULT, results.append,
                             topics.EVENTS_QOS)
    graph = GraphProcess()
    stopping = {"signal": None}

    def on_signal(signum: int, _frame: object) -> None:
        stopping["signal"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    code = 0
    started = time.monotonic()
    try:
        if args.record:
            graph.start("recorder", node_command(RECORDER, rec_files))
        for proc in viewers + ([ProcessSpec((FOXGLOVE,))] if args.foxglove is not None
                               else []):
            graph.start(proc.name, process_command(proc, files), process_env(proc, priority))
        instrument_proc = None
        for proc in processes(args.layout, sim_hardware=not args.no_sim_hardware):
            # With the loop on SCHED_FIFO the supervisor's niceness would only make it
            # yield to the machine's other work, not to the loop: nice 0 then.
            graph.start(proc.name, process_command(proc, files, nice=priority == 0),
                        process_env(proc, priority))
            if any(n.name == "instrument" for n in proc.nodes):
                instrument_proc = proc.name
        while True:
            rclpy.spin_once(node, timeout_sec=0.1)
            exited = graph.exited()
            if stopping["signal"] is not None:
                print("graph: interrupted, stopping the nodes", file=sys.stderr)
                break
            if instrument_proc is not None and exited.get(instrument_proc) == 0:
                # Give the supervisor a moment to publish the last result.
                end = time.monotonic() + 2.0
                expected = args.episodes or 1
                while time.monotonic() < end and len(results) < expected:
                    rclpy.spin_once(node, timeout_sec=0.05)
                break
            failed = {n: c for n, c in exited.items()}
            if failed:
                for name, rc in failed.items():
                    print(f"graph: node '{name}' exited unexpectedly with "
                          f"{exit_description(rc)}", file=sys.stderr)
                code = 1
                break
            if args.timeout_s and time.monotonic() - started > args.timeout_s:
                print(f"graph: stopping after the {args.timeout_s:g} s timeout", file=sys.stderr)
                code = 1
                break
    finally:
        graph.stop()
        destroy_nodes([node], "graph")
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    for r in results:
        d_um2 = r.diffusion_coefficient * 1e12
        print(format_summary(_summary(r), f"graph episode {r.episode_index} (seed {r.seed}, "
                                          f"{r.duration:g} s, D = {d_um2:g} um^2/s)"))
    if args.plot:
        code = _plot(args.record, args.plot) or code
        if plot_tmp:
            shutil.rmtree(plot_tmp, ignore_errors=True)
    return code


def _plot(bag: str, png: str) -> int:
    """Draw the recorded run; 0, or 1 with one line when the bag cannot be drawn."""
    from dh_tracker_bag.core import BagError
    from dh_tracker_bag.core.plot import plot_run

    try:
        missing = plot_run(bag, png)
    except (BagError, ValueError, OSError) as error:
        print(f"graph: --plot {png}: {error}", file=sys.stderr)
        return 1
    print(f"graph: wrote {png}" + (f" ({missing})" if missing else ""))
    return 0


def _summary(r: object) -> dict[str, float]:
    mae = np.asarray(r.mae) * 1e9  # type: ignore[attr-defined]
    return {
        "tracking_time_s": r.tracking_time,  # type: ignore[attr-defined]
        "lost_fraction": float(r.lost),  # type: ignore[attr-defined]
        "error_xy_nm": r.error_xy * 1e9,  # type: ignore[attr-defined]
        "error_xyz_nm": r.error_xyz * 1e9,  # type: ignore[attr-defined]
        "mae_x_nm": mae[0], "mae_y_nm": mae[1], "mae_z_nm": mae[2],
        "mean_counts_per_scan": r.mean_counts_per_scan,  # type: ignore[attr-defined]
        "count_rate_kcps": r.count_rate * 1e-3,  # type: ignore[attr-defined]
        "loop_delay_scans": r.loop_delay_scans,  # type: ignore[attr-defined]
        "deadline_misses": r.deadline_misses,  # type: ignore[attr-defined]
        "max_lateness_us": r.max_lateness * 1e6,  # type: ignore[attr-defined]
    }


if __name__ == "__main__":
    raise SystemExit(main())

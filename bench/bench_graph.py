"""Benchmark of the node graph on this machine (not a test; prints and writes numbers).

    . ./env.sh && python bench/bench_graph.py [--lockstep-s 5] [--realtime-s 60]
        [--variants separate:events,sim_hardware:events,single:events] [--py-spy DIR]

Each variant is a process layout (graph_description.LAYOUTS) and an executor
(``events``: rclpy's EventsExecutor, ``single``: the SingleThreadedExecutor), run one after
the other in one invocation so they are compared under the same machine load:

* lockstep: simulated seconds per wall second (target >= 1x real time);
* realtime: achieved scan rate (target 2000 +/- 2 scans/s), photon_scan -> stage/state
  latency p50/p99/max (target p99 <= 500 us), the fraction of scans built on the state
  answering the previous scan (target >= 99 %), CPU per process.

The nodes time themselves (DH_TRACKER_PROFILE, ros_params.CallbackTiming): the instrument
stamps each scan it publishes and each stage state it receives, so the latency is the
round trip instrument -> tracker -> stage -> instrument as the instrument sees it, and no
extra subscriber loads the machine. The bench's own node only listens to episode events
(to read each process's CPU time from /proc/<pid>/stat at the start and the end of the
episode). Per-callback times of every node are kept in the results too.

Results go to bench/results/graph.json (``--out``), with /proc/loadavg before and after
each run: the machine may be shared. Runs in its own ROS domain (DH_BENCH_DOMAIN) on
loopback.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
import yaml
from benchlib import ROOT, cpu_seconds

from dh_tracker_bringup.graph import process_command, stop_processes
from dh_tracker_bringup.graph_description import LAYOUTS, processes
from dh_tracker_common import topics
from dh_tracker_msgs.msg import EpisodeEvent, EpisodeResult

DEFAULT_VARIANTS = "separate:events,separate:single,sim_hardware:events,single:events"


def loadavg() -> str:
    return Path("/proc/loadavg").read_text().strip()


def run(layout: str, executor: str, mode: str, duration_s: float, tmp: Path,
        py_spy: Path | None, nice: bool = True) -> dict:
    """One episode of one variant; returns its numbers."""
    tag = f"{layout}_{executor}{'' if nice else '_flat'}_{mode}"
    profile = tmp / tag
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("DH_BENCH_DOMAIN", "91"),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", DH_TRACKER_EXECUTOR=executor,
               DH_TRACKER_PROFILE=str(profile), PYTHONUNBUFFERED="1")
    files = [str(ROOT / "config/graph.yaml")]
    if mode == "realtime":
        files.append(str(ROOT / "config/realtime.yaml"))
    override = tmp / f"{tag}.yaml"
    # The whole episode is timed even if the particle is lost (the result still says so).
    override.write_text(yaml.safe_dump({
        "instrument": {"ros__parameters": {"episode_duration_s": duration_s}},
        "supervisor": {"ros__parameters": {"end_episode_on_loss": False}}}))
    files.append(str(override))

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_monitor", context=context)
    procs = {p.name: p for p in processes(layout)}
    running: dict[str, subprocess.Popen] = {}
    marks: dict[str, tuple[float, dict[str, float]]] = {}

    last_cpu: dict[str, float] = {}

    def sample_cpu() -> dict[str, float]:
        for n, p in running.items():
            cpu = cpu_seconds(p.pid)
            if cpu is not None:       # None: exited, keep its last reading
                last_cpu[n] = cpu
        return dict(last_cpu)

    def on_event(msg: EpisodeEvent) -> None:
        key = "start" if msg.event == EpisodeEvent.EVENT_START else "end"
        if key not in marks:
            marks[key] = (time.monotonic(), sample_cpu())

    node.create_subscription(EpisodeEvent, topics.EPISODE_EVENT, on_event, topics.EVENTS_QOS)
    results: list[EpisodeResult] = []
    node.create_subscription(EpisodeResult, topics.EPISODE_RESULT, results.append,
                             topics.EVENTS_QOS)
    load_before = loadavg()
    logs = {n: open(tmp / f"{tag}_{n}.log", "w") for n in procs}
    for name, proc in procs.items():
        running[name] = subprocess.Popen(process_command(proc, files, nice=nice), env=env,
                                         stdout=logs[name], stderr=subprocess.STDOUT)
    instrument = next(n for n, p in procs.items() if any(s.name == "instrument"
                                                         for s in p.nodes))
    spies = []
    executor_ = rclpy.executors.SingleThreadedExecutor(context=context)
    executor_.add_node(node)
    deadline = time.monotonic() + duration_s * 20 + 60
    while running[instrument].poll() is None and time.monotonic() < deadline:
        executor_.spin_once(timeout_sec=0.05)
        sample_cpu()
        if py_spy is not None and "start" in marks and not spies:
            py_spy.mkdir(parents=True, exist_ok=True)
            spies = [subprocess.Popen(
                ["py-spy", "record", "--pid", str(p.pid), "--rate", "250", "--format", "raw",
                 "--duration", str(max(1, int(min(duration_s, 10)))), "--nonblocking",
                 "-o", str(py_spy / f"{tag}_{n}.txt")],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                for n, p in running.items()]
    for _ in range(40):                       # the end event may still be in flight
        if "end" in marks and results:
            break
        executor_.spin_once(timeout_sec=0.05)
    stop_processes(running.values(), timeout_s=10)
    for s in spies:
        s.wait(30)
    executor_.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)

    timings = {f.stem: json.loads(f.read_text()) for f in sorted(profile.glob("*.json"))}
    out: dict = {"layout": layout, "executor": executor, "niceness": nice, "mode": mode,
                 "simulated_s": duration_s, "processes": list(procs),
                 "loadavg_before": load_before, "loadavg_after": loadavg()}
    inst = timings.get("instrument", {})
    rate = inst.get("scan_rate_hz")
    if "start" in marks and "end" in marks:
        wall = marks["end"][0] - marks["start"][0]
        cpu0, cpu1 = marks["start"][1], marks["end"][1]
        out["episode_wall_s"] = wall
        out["cpu_fraction_per_process"] = {n: (cpu1[n] - cpu0[n]) / wall
                                           for n in cpu1 if n in cpu0}
        # CPU time per scan over all processes: what the graph costs, whatever the load
        # (2 cores give at most 2e6 / this scans per second).
        scans = timings.get("instrument", {}).get("scans_sent") or 0
        if scans:
            out["cpu_us_per_scan"] = sum(cpu1[n] - cpu0[n] for n in cpu1 if n in cpu0) \
                / scans * 1e6
    out["scans_published"] = inst.get("scans_published")
    if results:
        r = results[0]
        out["episode"] = {"lost": bool(r.lost), "tracking_time_s": r.tracking_time,
                          "error_xy_nm": r.error_xy * 1e9, "error_xyz_nm": r.error_xyz * 1e9}
    if mode == "lockstep":
        out["speed_x_realtime"] = rate / 2000.0 if rate else None
    else:
        out["scan_rate_hz"] = rate
        scans = inst.get("scans_in_episode") or 0
        out["fresh_fraction"] = inst.get("fresh_scans", 0) / max(1, scans - 1)
        out["scans_dropped"] = inst.get("scans_dropped")
    lat = inst.get("scan_to_state")
    if lat:
        out["latency_us"] = {k: lat[k] for k in ("n", "p50_us", "p99_us", "max_us")}
        out["latency_us"]["answered_fraction"] = lat["n"] / max(1, inst.get("scans_sent", 1))
    out["callbacks_us"] = {n: t.get("callbacks", {}) for n, t in timings.items()}
    return out


def summary_line(r: dict) -> str:
    cpu = ", ".join(f"{n} {100 * c:.0f}%" for n, c in r.get("cpu_fraction_per_process",
                                                            {}).items())
    lat = r.get("latency_us", {})
    variant = f"{r['layout']}:{r['executor']}{'' if r['niceness'] else ':flat'}"
    head = f"{variant:>19s} {r['mode']:<8s}"
    lat_text = (f"latency p50 {lat.get('p50_us', float('nan')):.0f} "
                f"p99 {lat.get('p99_us', float('nan')):.0f} "
                f"max {lat.get('max_us', float('nan')):.0f} us")
    if r["mode"] == "lockstep":
        return f"{head} {r.get('speed_x_realtime') or float('nan'):.2f}x real time, {lat_text}; " \
               f"CPU {cpu}, {r.get('cpu_us_per_scan', float('nan')):.0f} us per scan"
    return (f"{head} {r.get('scan_rate_hz') or float('nan'):.1f} scans/s, {lat_text}, "
            f"fresh {100 * r.get('fresh_fraction', 0):.1f}%, dropped {r.get('scans_dropped')}, "
            f"{'lost' if r.get('episode', {}).get('lost') else 'tracked'}; CPU {cpu}, "
            f"{r.get('cpu_us_per_scan', float('nan')):.0f} us per scan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lockstep-s", type=float, default=5.0,
                        help="simulated length of each lockstep episode (0: skip), s")
    parser.add_argument("--realtime-s", type=float, default=60.0,
                        help="length of each real-time episode (0: skip), s")
    parser.add_argument("--variants", default=DEFAULT_VARIANTS,
                        help=f"layout:executor[:flat],... (layouts: {', '.join(LAYOUTS)}; "
                             "executors: events, single; flat: every process at nice 0)")
    parser.add_argument("--py-spy", type=Path, help="also record py-spy profiles (raw "
                        "collapsed stacks) of every process of each lockstep run here")
    parser.add_argument("--out", default=str(ROOT / "bench/results/graph.json"))
    args = parser.parse_args()
    variants = [tuple(v.split(":")) for v in args.variants.split(",")]
    for v in variants:
        if not 2 <= len(v) <= 3 or v[0] not in LAYOUTS or v[1] not in ("events", "single") \
                or v[2:] not in ((), ("flat",)):
            parser.error(f"variant {':'.join(v)!r}; expected layout:executor[:flat] with a "
                         f"layout among {', '.join(LAYOUTS)} and executor events or single")
    results = {"nproc": os.cpu_count(), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                 time.gmtime()),
               "command": " ".join(sys.argv), "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        for mode, duration in (("lockstep", args.lockstep_s), ("realtime", args.realtime_s)):
            if duration <= 0:
                continue
            for layout, executor, *flat in variants:
                spy = args.py_spy if mode == "lockstep" else None
                r = run(layout, executor, mode, duration, Path(tmp), spy, nice=not flat)
                results["runs"].append(r)
                print(summary_line(r), f"[load {r['loadavg_before']}]", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

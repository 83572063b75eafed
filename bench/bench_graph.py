"""Benchmark of the node graph on this machine (not a test; prints and writes numbers).

    . ./env.sh && python bench/bench_graph.py [--realtime-s 60] [--lockstep-s 5]

* lockstep: simulated seconds per wall second for an episode (target >= 1x real time);
* realtime: achieved scan rate, photon_scan -> stage/state latency (p50/p99/max, measured
  at a monitor process from the arrival of scan k to the arrival of the state answering it),
  the fraction of scans built on the state answering the previous scan (the instrument's
  own count), and CPU time per node.

Results go to bench/results/graph.json. Runs in its own ROS domain on loopback.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import PointStamped

from dh_tracker_control.graph import node_command
from dh_tracker_control.graph_description import GRAPH
from dh_tracker_msgs.msg import PhotonScan
from dh_tracker_sim import topics
from dh_tracker_sim.conversions import stamp_to_ns

ROOT = Path(__file__).resolve().parents[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(mode: str, duration_s: float, tmp: Path) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("DH_BENCH_DOMAIN", "91"),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    files = [str(ROOT / "config/graph.yaml")]
    if mode == "realtime":
        files.append(str(ROOT / "config/realtime.yaml"))
    override = tmp / f"{mode}.yaml"
    override.write_text(yaml.safe_dump({"instrument": {"ros__parameters": {
        "episode_duration_s": duration_s, "min_scan_subscribers": 3}}}))
    files.append(str(override))

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_monitor", context=context)
    scan_at: dict[int, int] = {}
    state_at: dict[int, int] = {}
    node.create_subscription(PhotonScan, topics.PHOTON_SCAN, lambda m: scan_at.setdefault(
        stamp_to_ns(m.header.stamp), time.perf_counter_ns()), topics.LOOP_QOS)
    node.create_subscription(PointStamped, topics.STAGE_STATE, lambda m: state_at.setdefault(
        stamp_to_ns(m.header.stamp), time.perf_counter_ns()), topics.STATE_QOS)
    logs = {s.name: open(tmp / f"{mode}_{s.name}.log", "w") for s in GRAPH}
    procs = {s.name: subprocess.Popen(node_command(s, files), env=env, stdout=logs[s.name],
                                      stderr=subprocess.STDOUT) for s in GRAPH}
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    started = None
    while procs["instrument"].poll() is None:
        executor.spin_once(timeout_sec=0.05)
        if started is None and scan_at:
            started = min(scan_at.values())
    ended = max(scan_at.values()) if scan_at else time.perf_counter_ns()
    cpu = {n: cpu_seconds(p.pid) for n, p in procs.items() if p.poll() is None}
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(2)
    for p in procs.values():
        p.wait(10)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    wall = (ended - (started or ended)) * 1e-9
    out = {"mode": mode, "simulated_s": duration_s, "scans_seen": len(scan_at),
           "wall_s": wall, "cpu_s_per_node": cpu}
    if mode == "lockstep":
        out["speed_x_realtime"] = duration_s / wall if wall else float("nan")
    else:
        lat = np.array([state_at[s] - scan_at[s] for s in scan_at if s in state_at]) * 1e-3
        out["scan_rate_hz"] = len(scan_at) / wall if wall else float("nan")
        out["states_seen"] = len(state_at)
        out["latency_us"] = {"answered_fraction": len(lat) / max(1, len(scan_at))}
        if lat.size:
            out["latency_us"].update(p50=float(np.percentile(lat, 50)),
                                     p99=float(np.percentile(lat, 99)), max=float(lat.max()))
        text = (tmp / "realtime_instrument.log").read_text()
        match = re.search(r"after (\d+) scans, (\d+) of (\d+) scans on the state", text)
        if match:
            out["fresh_fraction"] = int(match.group(2)) / max(1, int(match.group(3)))
        out["cpu_fraction_per_node"] = {n: c / max(wall, 1e-9) for n, c in cpu.items()}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lockstep-s", type=float, default=5.0)
    parser.add_argument("--realtime-s", type=float, default=60.0)
    parser.add_argument("--out", default=str(ROOT / "bench/results/graph.json"))
    args = parser.parse_args()
    results = {"executor": os.environ.get("DH_TRACKER_EXECUTOR", "events"), "nproc": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        results["lockstep"] = run("lockstep", args.lockstep_s, Path(tmp))
        print(json.dumps(results["lockstep"], indent=2), flush=True)
        results["realtime"] = run("realtime", args.realtime_s, Path(tmp))
        print(json.dumps(results["realtime"], indent=2), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

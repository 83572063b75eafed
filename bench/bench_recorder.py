"""Benchmark of the bag recorder on the running graph (not a test; prints and writes numbers).

    . ./env.sh && python bench/bench_recorder.py [--realtime-s 10] [--lockstep-s 3]

Records every topic of a graph run (instrument, stage, tracker, supervisor and the recorder,
each its own process, as ``graph --record`` starts them) and reports, per topic:

* ``written``: messages in the bag; ``unique``: distinct header stamps among them;
* ``expected``: distinct messages the graph published, where the protocol fixes it: one
  scan, ground truth and /clock (lockstep) per scan (the END event's scan count), one
  command and estimate per scan in lockstep; in real time the tracker's command/estimate
  count and the stage's state count are not known in advance, so an independent raw
  subscriber in this process counts what it received (``counter``) as a second witness;
* ``lost``: expected - unique (a lockstep re-send publishes a scan twice: the bag keeps both,
  so written >= unique);

and, as a load at 2 kHz on every loop topic whatever speed the graph reaches here (mode
``replay``), the player publishing a library episode bag (scan, truth, command, state and
estimate at 2 kHz each) while the recorder records it: expected = the source bag's counts;

and the recorder's CPU use (utime + stime from /proc/<pid>/stat) over the recording window,
in % of one core. Results go to bench/results/recorder.json. Own ROS domain, loopback.
Timings on a shared 2-core machine are noisy.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import rclpy
import yaml
from benchlib import ROOT, cpu_seconds, out_path, parser
from rclpy.executors import SingleThreadedExecutor

from dh_tracker_bag.core import BagReader
from dh_tracker_bag.msg_types import message_class
from dh_tracker_bag.ros_qos import recording_qos
from dh_tracker_bringup.graph import node_command, stop_processes
from dh_tracker_bringup.graph_description import GRAPH, RECORDER

SCAN_STAMPED = ("/photon_scan", "/particle/ground_truth", "/stage/command",
                "/tracker/estimate")


class Counter:
    """Raw subscriber to every topic: counts messages and distinct stamps it receives."""

    def __init__(self, domain: int) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_counter", context=self.context)
        self.counts: dict[str, int] = defaultdict(int)
        self.stamps: dict[str, set] = defaultdict(set)
        self.subs: dict[str, object] = {}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.node.create_timer(0.1, self._discover)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                return

    def _discover(self) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self.subs or topic in ("/rosout", "/parameter_events"):
                continue
            pubs = self.node.get_publishers_info_by_topic(topic)
            if not pubs:
                continue

            def on(data: bytes, topic: str = topic) -> None:
                self.counts[topic] += 1
                self.stamps[topic].add(data[4:12])

            qos = recording_qos([p.qos_profile for p in pubs], 1000)
            self.subs[topic] = self.node.create_subscription(message_class(types[0]), topic,
                                                             on, qos, raw=True)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run(mode: str, duration_s: float, tmp: Path, counter_on: bool) -> dict:
    domain = int(os.environ.get("DH_BENCH_DOMAIN", os.environ.get("ROS_DOMAIN_ID", "29")))
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    files = [str(ROOT / "config/graph.yaml")]
    if mode == "realtime":
        files.append(str(ROOT / "config/realtime.yaml"))
    bag = tmp / f"{mode}_bag"
    override = tmp / f"{mode}.yaml"
    override.write_text(yaml.safe_dump({
        "instrument": {"ros__parameters": {"episode_duration_s": duration_s,
                                           "min_scan_subscribers": 3 + counter_on}},
        # record the whole episode even if the slow real-time loop loses the particle
        "supervisor": {"ros__parameters": {"end_episode_on_loss": False}},
        "recorder": {"ros__parameters": {"output": str(bag)}}}))
    counter = Counter(domain) if counter_on else None
    procs = {}
    rec_files = files + [str(ROOT / "config/recorder.yaml"), str(override)]
    procs["recorder"] = subprocess.Popen(node_command(RECORDER, rec_files), env=env,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    logs = {}
    for spec in GRAPH:
        logs[spec.name] = tmp / f"{mode}_{spec.name}.log"
        with open(logs[spec.name], "w") as log:
            procs[spec.name] = subprocess.Popen(node_command(spec, files + [str(override)]),
                                                env=env, stdout=log, stderr=subprocess.STDOUT)
    samples: list[tuple[float, float]] = []
    pid = procs["recorder"].pid
    started = time.monotonic()
    while procs["instrument"].poll() is None and time.monotonic() - started < 30 + 20 * duration_s:
        cpu = cpu_seconds(pid)
        if cpu is not None:
            samples.append((time.time(), cpu))
        time.sleep(0.2)
    time.sleep(0.2)                          # the recorder drains the rest on SIGINT
    cpu = cpu_seconds(pid)
    if cpu is not None:
        samples.append((time.time(), cpu))
    stop_processes(procs.values(), timeout_s=10)
    if counter is not None:
        counter.close()

    with BagReader(bag) as reader:
        topics = {t.topic: t.count for t in reader.topics()}
        unique = {t: len({m.data[4:12] for m in reader.messages([t])}) for t in topics}
        events = [reader.decode(m) for m in reader.messages(["/episode/event"])]
        t0, t1 = reader.start_ns * 1e-9, reader.end_ns * 1e-9
    scans = sum(int(e.scans) for e in events if e.event == 1)
    # In real time the instrument drops a backlog beyond max_catch_up_scans (and logs how
    # many at the episode's end): those scans were never published, so they are not the
    # recorder's loss.
    dropped = sum(int(n) for n in re.findall(r"(\d+) dropped", logs["instrument"].read_text()))
    published = scans - dropped
    window = [(t, c) for t, c in samples if t0 - 0.2 <= t <= t1 + 0.2]
    if len(window) >= 2:
        cpu_pct = 100 * (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
    else:
        cpu_pct = float("nan")
    rows = {}
    for topic in sorted(topics):
        expected = None
        if topic in ("/photon_scan", "/particle/ground_truth") or (
                mode == "lockstep" and topic in ("/stage/command", "/tracker/estimate",
                                                 "/clock")):
            expected = published
        seen = counter.counts.get(topic) if counter else None
        seen_unique = len(counter.stamps.get(topic, ())) if counter else None
        ref = expected if expected is not None else seen_unique
        lost = None if ref is None else max(0, ref - unique[topic])
        rows[topic] = {"written": topics[topic], "unique": unique[topic], "expected": expected,
                       "counter": seen, "counter_unique": seen_unique, "lost": lost,
                       "loss_pct": None if not ref else 100.0 * lost / ref}
    duration = t1 - t0
    return {"mode": mode, "episode_duration_s": duration_s, "scans": scans,
            "scans_dropped_by_instrument": dropped,
            "bag_duration_s": duration,
            "scan_rate_hz": scans / duration if duration > 0 else None,
            "messages_written": sum(topics.values()),
            "message_rate_hz": sum(topics.values()) / duration if duration > 0 else None,
            "recorder_cpu_pct_of_one_core": cpu_pct,
            "recorder_cpu_s": samples[-1][1] if samples else None,
            "bag_bytes": sum(p.stat().st_size for p in bag.iterdir()), "topics": rows}


def run_replay(duration_s: float, tmp: Path, depth: int | None = None) -> dict:
    """2 kHz on every loop topic: the player publishes a library episode bag (scan, truth,
    command, state, estimate at 2 kHz each) and the recorder records it."""
    from dh_tracker_tuning.episode_bags import library_config, write_episode_bag

    domain = int(os.environ.get("DH_BENCH_DOMAIN", os.environ.get("ROS_DOMAIN_ID", "29")))
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    source = tmp / "replay_source"
    write_episode_bag(source, seed=0, config=library_config(1.0, duration_s))
    bag = tmp / "replay_bag"
    bin_dir = ROOT / "install/dh_tracker_bag/lib/dh_tracker_bag"
    rec = subprocess.Popen([str(bin_dir / "recorder"), "--ros-args", "-p",
                            f"output:={bag}", "-p", "stats_period_s:=0.0"]
                           + (["-p", f"depth:={depth}"] if depth else []), env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = tmp / "player.log"
    with open(log, "w") as f:
        player = subprocess.Popen([str(bin_dir / "player"), "--ros-args", "-p", f"bag:={source}",
                                   "-p", "wait_for_subscribers:=1", "-p", "delay_s:=2.0"],
                                  env=env, stdout=f, stderr=subprocess.STDOUT)
    samples: list[tuple[float, float]] = []
    started = time.monotonic()
    while player.poll() is None and time.monotonic() - started < 60 + 5 * duration_s:
        cpu = cpu_seconds(rec.pid)
        if cpu is not None:
            samples.append((time.time(), cpu))
        time.sleep(0.2)
    time.sleep(0.2)                          # the recorder drains the rest on SIGINT
    cpu = cpu_seconds(rec.pid)
    if cpu is not None:
        samples.append((time.time(), cpu))
    rec.send_signal(2)
    rec.wait(20)
    with BagReader(source) as src, BagReader(bag) as out:
        sent = {t.topic: t.count for t in src.topics()}
        got = {t.topic: t.count for t in out.topics()}
        t0, t1 = out.start_ns * 1e-9, out.end_ns * 1e-9
        src_duration = src.duration_ns * 1e-9
    window = [(t, c) for t, c in samples if t0 - 0.2 <= t <= t1 + 0.2]
    cpu_pct = (100 * (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
               if len(window) >= 2 else float("nan"))
    rows = {t: {"written": got.get(t, 0), "unique": None, "expected": n, "counter": None,
                "counter_unique": None, "lost": n - got.get(t, 0),
                "loss_pct": 100.0 * (n - got.get(t, 0)) / n} for t, n in sorted(sent.items())}
    duration = t1 - t0
    return {"mode": "replay", "episode_duration_s": duration_s, "recorder_depth": depth,
            "scans": sent.get("/photon_scan", 0), "bag_duration_s": duration,
            "source_duration_s": src_duration,
            "scan_rate_hz": sent.get("/photon_scan", 0) / duration if duration > 0 else None,
            "messages_written": sum(got.values()),
            "message_rate_hz": sum(got.values()) / duration if duration > 0 else None,
            "recorder_cpu_pct_of_one_core": cpu_pct,
            "recorder_cpu_s": samples[-1][1] if samples else None,
            "player_log": log.read_text().strip().splitlines()[-1:],
            "bag_bytes": sum(p.stat().st_size for p in bag.iterdir()), "topics": rows}


def main() -> None:
    p = parser(__doc__.splitlines()[0], "recorder")
    p.add_argument("--realtime-s", type=float, default=10.0,
                   help="real-time graph episode, s (0: skip)")
    p.add_argument("--lockstep-s", type=float, default=3.0,
                   help="lockstep graph episode, s (0: skip)")
    p.add_argument("--replay-s", type=float, default=10.0,
                   help="player-driven 2 kHz load on every loop topic, s (0: skip)")
    p.add_argument("--depth", type=int, default=None,
                   help="recorder subscription depth in replay mode (None: its own)")
    p.add_argument("--no-counter", action="store_true",
                   help="no independent counting subscriber in real time")
    args = p.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="dh_bench_rec_") as tmp:
        for mode, seconds in (("replay", args.replay_s), ("realtime", args.realtime_s),
                              ("lockstep", args.lockstep_s)):
            if seconds <= 0:
                continue
            if mode == "replay":
                r = run_replay(seconds, Path(tmp), args.depth)
            else:
                r = run(mode, seconds, Path(tmp), counter_on=mode == "realtime"
                        and not args.no_counter)
            results.append(r)
            print(f"{mode}: {r['scans']} scans in {r['bag_duration_s']:.2f} s "
                  f"({r['scan_rate_hz']:.0f} scans/s), {r['messages_written']} messages "
                  f"({r['message_rate_hz']:.0f}/s), recorder CPU "
                  f"{r['recorder_cpu_pct_of_one_core']:.1f} % of one core"
                  + (f"; the instrument dropped {r['scans_dropped_by_instrument']} scans it was "
                     "late for (never published)" if r.get("scans_dropped_by_instrument")
                     else ""))
            for topic, row in r["topics"].items():
                loss = "" if row["loss_pct"] is None else f"{row['loss_pct']:.3f} %"
                print(f"  {topic:<24} written {row['written']:>7} "
                      f"unique {row['unique'] if row['unique'] is not None else '-':>7} "
                      f"expected {row['expected'] if row['expected'] is not None else '-':>7} "
                      f"counter {row['counter'] if row['counter'] is not None else '-':>7} "
                      f"lost {row['lost'] if row['lost'] is not None else '-':>5} {loss}")
    out = out_path(args, "recorder")
    out.write_text(json.dumps({"machine": f"{os.cpu_count()} CPUs (shared, noisy)",
                               "runs": results}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

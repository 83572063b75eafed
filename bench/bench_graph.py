"""Benchmark of the node graph on this machine (not a test; prints and writes numbers).

    . ./env.sh && python bench/bench_graph.py --lockstep-s 0 --realtime-s 60 \
        --variants separate:events,single:events --priorities 80,0 --out /tmp/graph.json
    python bench/bench_graph.py --help        # every option with its default

Real-time runs (``--realtime-s``, one episode per variant and priority) report: tracking
time and E_xy next to the reference runner's (lockstep's, bit-identical) for the same seed;
the tracker's reaction time (photon_scan callback entered -> stage/command published,
inside the node) p50/p99/max; the loop latency photon_scan published -> stage/state
received p50/p99/p99.9/max; the fresh fraction; dropped scans; CPU per scan over all
processes; /proc/loadavg and the busiest other processes beside each run; the machine's
per-thread arithmetic floor (bench_evaluator's compiled photon-sample loop) once per
invocation, so that machines compare. ``--priorities`` runs every variant with the loop's
processes at each SCHED_FIFO priority (0: normal scheduling).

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

Results go to ``--out`` (default: a new build/bench/graph_<UTC time>.json; an existing
file is never overwritten), with /proc/loadavg before and after each run: the machine may
be shared. Runs in its own ROS domain (DH_BENCH_DOMAIN) on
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
from benchlib import ROOT, bag_counts, busy_processes, cpu_seconds, default_out, per_thread_floor

from dh_tracker_bringup.graph import process_command, recorder_overrides, stop_processes
from dh_tracker_bringup.graph_description import (
    LAYOUTS,
    RECORDER,
    ProcessSpec,
    instrument_waits,
    params_files,
    process_env,
    processes,
    selection_files,
    viewer_processes,
)
from dh_tracker_common import topics
from dh_tracker_msgs.msg import EpisodeEvent, EpisodeResult

DEFAULT_VARIANTS = "separate:events,single:events"


def busiest_others(own: set[int], n: int = 4) -> list[str]:
    """The other processes using the most CPU now (ps), to record beside a number."""
    try:
        out = subprocess.run(["ps", "-eo", "pid,ni,pcpu,comm,args", "--sort=-pcpu"],
                             capture_output=True, text=True, timeout=10).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return []
    rows = []
    for line in out[1:]:
        fields = line.split(None, 4)
        if len(fields) < 4 or int(fields[0]) in own or float(fields[2]) < 5.0:
            continue
        rows.append(f"{fields[2]}% nice {fields[1]} {fields[4][:90] if len(fields) > 4 else ''}")
        if len(rows) >= n:
            break
    return rows


def reference_episode(seed: int, duration_s: float, diffusion: float) -> dict:
    """The reference runner's episode (the lockstep graph's, count for count)."""
    from dh_tracker_sim.core.config import MotionConfig
    from dh_tracker_tuning.core import EpisodeConfig, run_episodes

    config = EpisodeConfig(duration_s=duration_s,
                           motion=MotionConfig(diffusion_um2_per_s=diffusion))
    m = run_episodes(config, [seed], stop_on_loss=False).metrics
    return {"tracking_time_s": float(m.tracking_time_s[0]), "lost": bool(m.lost[0]),
            "error_xy_nm": float(m.error_xy_nm[0]), "error_xyz_nm": float(m.error_xyz_nm[0])}


def loadavg() -> str:
    return Path("/proc/loadavg").read_text().strip()


def run(layout: str, executor: str, mode: str, duration_s: float, tmp: Path,
        py_spy: Path | None, nice: bool = True, priority: int = 0, seed: int = 0,
        diffusion: float = 1.0, extra_params: dict | None = None,
        viewer: bool = False, record: bool = False, busy: int = 0) -> dict:
    """One episode of one variant (with the live view's processes beside it when
    ``viewer``, recorded as ``graph --record`` records when ``record``, beside ``busy``
    busy processes); returns its numbers."""
    tag = (f"{layout}_{executor}{'' if nice else '_flat'}_{mode}_p{priority}"
           f"{'_viewer' if viewer else ''}{'_record' if record else ''}_b{busy}")
    profile = tmp / tag
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("DH_BENCH_DOMAIN", "91"),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", DH_TRACKER_EXECUTOR=executor,
               DH_TRACKER_PROFILE=str(profile), PYTHONUNBUFFERED="1")
    # the params files the graph command loads for this clock mode, layout and D (the
    # loop's declared delay, the estimator and its tuned settings), so that the benchmark
    # runs what the plain command runs
    files = params_files(mode, str(ROOT / "config")) + selection_files(
        mode, layout, diffusion_um2_per_s=diffusion, directory=str(ROOT / "config"))
    override = tmp / f"{tag}.yaml"
    # The whole episode is timed even if the particle is lost (the result still says so).
    params = {
        "instrument": {"episode_duration_s": duration_s, "seed": seed,
                       "diffusion_um2_per_s": diffusion},
        "supervisor": {"end_episode_on_loss": False}}
    if viewer or record:  # they read photon_scan or loop/timing from scan 0: wait for them
        params["instrument"].update(instrument_waits(mode, recorder=record, viewers=viewer))
    bag = tmp / f"{tag}_bag"
    if record:        # what graph --record runs
        params["recorder"] = recorder_overrides(str(bag), mode)
    for node, values in (extra_params or {}).items():
        params.setdefault(node, {}).update(values)
    override.write_text(yaml.safe_dump({n: {"ros__parameters": v} for n, v in params.items()}))
    files.append(str(override))

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_monitor", context=context)
    procs = {p.name: p for p in processes(layout)}
    loop_names = set(procs)
    if viewer:
        procs.update({p.name: p for p in viewer_processes()})
    if record:
        procs["recorder"] = ProcessSpec((RECORDER,))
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
    with busy_processes(busy):
        for name, proc in procs.items():
            # the recorder's own params file, then the run's overrides (as graph --record)
            proc_files = (files[:-1] + [str(ROOT / "config/recorder.yaml"), files[-1]]
                          if name == "recorder" else files)
            running[name] = subprocess.Popen(process_command(proc, proc_files,
                                                             nice=(nice and priority == 0)
                                                             or name not in loop_names),
                                             env=dict(env, **process_env(proc, priority)),
                                             stdout=logs[name], stderr=subprocess.STDOUT)
        others = busiest_others({p.pid for p in running.values()} | {os.getpid()})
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
                 "viewer": viewer, "record": record, "busy_processes": busy,
                 "realtime_priority": priority, "seed": seed, "diffusion_um2_per_s": diffusion,
                 "simulated_s": duration_s, "processes": list(procs),
                 "loadavg_before": load_before, "loadavg_after": loadavg(),
                 "busiest_other_processes": others,
                 "warnings": sorted({line.split("]: ", 1)[-1][:160]
                                     for n in procs
                                     for line in (tmp / f"{tag}_{n}.log").read_text()
                                     .splitlines() if "WARN" in line})}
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
            # the graph's own processes only (not the viewers beside it)
            out["cpu_us_per_scan_graph"] = sum(cpu1[n] - cpu0[n] for n in cpu1
                                               if n in cpu0 and n in loop_names) / scans * 1e6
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
        out["loop_delay_scans"] = inst.get("loop_delay_scans")
        out["deadline_misses"] = misses = inst.get("deadline_misses")
        out["deadline_misses_per_1e4"] = 1e4 * (misses or 0) / max(1, scans)
    tracker_cb = timings.get("tracker", {}).get("callbacks", {})
    reaction = tracker_cb.get("reaction (scan -> command published)")
    if reaction and reaction.get("n"):
        out["tracker_reaction_us"] = {k: reaction[k] for k in ("n", "p50_us", "p99_us",
                                                               "max_us")}
    age = tracker_cb.get("scan age on arrival (stamp -> callback)")
    if age and age.get("n"):
        out["scan_age_at_tracker_us"] = {k: age[k] for k in ("p50_us", "p99_us", "max_us")}
    lat = inst.get("scan_to_state")
    if lat:
        out["latency_us"] = {k: lat[k] for k in ("n", "p50_us", "p99_us", "p999_us", "p9999_us",
                                                       "max_us") if k in lat}
        out["latency_us"]["answered_fraction"] = lat["n"] / max(1, inst.get("scans_sent", 1))
    out["callbacks_us"] = {n: t.get("callbacks", {}) for n, t in timings.items()}
    if record:
        out["bag"] = bag_counts(bag, published_counts(timings))
    return out


def published_counts(timings: dict) -> dict[str, int | None]:
    """What the loop topics' publishers counted in their timing files: the instrument's
    scans published (lock-on repeats included), the tracker's scans answered, the stage's
    states."""
    return {"/photon_scan": timings.get("instrument", {}).get("scans_published"),
            "/stage/command": timings.get("tracker", {}).get("scans_used"),
            "/stage/state": timings.get("stage", {}).get("states_published")}


def summary_line(r: dict) -> str:
    cpu = ", ".join(f"{n} {100 * c:.0f}%" for n, c in r.get("cpu_fraction_per_process",
                                                            {}).items())
    lat = r.get("latency_us", {})
    variant = (f"{r['layout']}:{r['executor']}{'' if r['niceness'] else ':flat'}"
               f"{'+viewer' if r.get('viewer') else ''}{'+record' if r.get('record') else ''}"
               f"{'+busy' * min(1, r.get('busy_processes', 0))}")
    bag = "".join(f"; {t} {c.get('in_bag')} in the bag of {c.get('published')}"
                  for t, c in r.get("bag", {}).items() if isinstance(c, dict))
    head = f"{variant:>19s} {r['mode']:<8s}"
    lat_text = (f"latency p50 {lat.get('p50_us', float('nan')):.0f} "
                f"p99 {lat.get('p99_us', float('nan')):.0f} "
                f"max {lat.get('max_us', float('nan')):.0f} us")
    if r["mode"] == "lockstep":
        return f"{head} {r.get('speed_x_realtime') or float('nan'):.2f}x real time, {lat_text}; " \
               f"CPU {cpu}, {r.get('cpu_us_per_scan', float('nan')):.0f} us per scan"
    ep, ref = r.get("episode", {}), r.get("reference", {})
    react = r.get("tracker_reaction_us", {})
    return (f"{head} FIFO {r['realtime_priority']}: tracked {ep.get('tracking_time_s', 0):.2f} s"
            f" (reference {ref.get('tracking_time_s', float('nan')):.2f} s), E_xy "
            f"{ep.get('error_xy_nm', float('nan')):.1f} nm (reference "
            f"{ref.get('error_xy_nm', float('nan')):.1f}); {lat_text}, p99.9 "
            f"{lat.get('p999_us', float('nan')):.0f} p99.99 "
            f"{lat.get('p9999_us', float('nan')):.0f}; reaction p50/p99/max "
            f"{react.get('p50_us', float('nan')):.0f}/{react.get('p99_us', float('nan')):.0f}/"
            f"{react.get('max_us', float('nan')):.0f} us; "
            f"{r.get('scan_rate_hz') or float('nan'):.1f} scans/s, "
            f"m = {r.get('loop_delay_scans')}: {r.get('deadline_misses')} deadline misses "
            f"({r.get('deadline_misses_per_1e4', float('nan')):.1f} per 10^4 scans), "
            f"dropped {r.get('scans_dropped')}; "
            f"CPU {cpu}, {r.get('cpu_us_per_scan', float('nan')):.0f} us per scan"
            + (f" ({r.get('cpu_us_per_scan_graph', float('nan')):.0f} without the viewers"
               f"{' and the recorder' if r.get('record') else ''})"
               if r.get("viewer") or r.get("record") else "") + bag)


def replay(profile: Path, gamma_nm: float = 500.0, window_s: float = 0.05,
           every: int = 5) -> int:
    """Print the last ``window_s`` before the loss from an instrument's profile (the scan
    trace DH_TRACKER_PROFILE=<folder> makes it keep): per scan its lateness, the delay of
    the stage state it was measured at (in scans; 0 = fresh), the particle, the scan
    centre (the stage) and the error; the stage position of the next scans is where the
    commands put it."""
    import numpy as np

    data = json.loads((profile / "instrument.json").read_text())
    trace = np.array(data.get("trace") or [], dtype=float)
    if not trace.size:
        print(f"{profile}/instrument.json has no scan trace", file=sys.stderr)
        return 1
    error = trace[:, 3:6] - trace[:, 6:9]
    dist = np.linalg.norm(error, axis=1)
    over = np.flatnonzero(dist > gamma_nm)
    end = int(over[0]) if over.size else len(trace) - 1
    start = max(0, end - int(round(window_s * 2000)))
    print(f"{'scan':>6} {'late us':>7} {'delay':>5} {'particle x y z (nm)':>24} "
          f"{'scan centre x y z (nm)':>24} {'error xyz':>9}")
    for i in list(range(start, end, every)) + [end]:
        k, late, delay = trace[i, :3]
        print(f"{int(k):6d} {late:7.0f} {int(delay):5d} "
              f"{trace[i, 6]:8.0f}{trace[i, 7]:8.0f}{trace[i, 8]:8.0f} "
              f"{trace[i, 3]:8.0f}{trace[i, 4]:8.0f}{trace[i, 5]:8.0f} {dist[i]:9.0f}")
    window = trace[start:end + 1]
    print(f"last {len(window)} scans: delay (scans) p50 {np.median(window[:, 2]):.0f}, max "
          f"{window[:, 2].max():.0f}; lateness p50 {np.median(window[:, 1]):.0f} us, max "
          f"{window[:, 1].max():.0f} us; "
          + (f"lost at scan {int(trace[end, 0])}" if over.size else "not lost in the trace"))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--lockstep-s", type=float, default=5.0,
                        help="simulated length of each lockstep episode (0: skip), s")
    parser.add_argument("--realtime-s", type=float, default=60.0,
                        help="length of each real-time episode (0: skip), s")
    parser.add_argument("--variants", default=DEFAULT_VARIANTS,
                        help=f"layout:executor[:flat],... (layouts: {', '.join(LAYOUTS)}; "
                             "executors: events, single; flat: every process at nice 0)")
    parser.add_argument("--py-spy", type=Path, help="also record py-spy profiles (raw "
                        "collapsed stacks) of every process of each lockstep run here")
    parser.add_argument("--priorities", default="80,0",
                        help="SCHED_FIFO priorities of the loop's processes, one run of each "
                             "variant per priority (0: normal scheduling)")
    parser.add_argument("--viewer", default="off",
                        help="off, on or off,on: each run without and/or with the live "
                             "view (tracker_viewer, sim_viewer) beside the graph; off,on "
                             "alternates them, so both see the same machine load")
    parser.add_argument("--record", default="off",
                        help="off, on or off,on: each run without and/or with the recorder "
                             "beside the graph, recording what graph --record does (in real "
                             "time the loop's topics); the bag is counted against the "
                             "publishers' own counts")
    parser.add_argument("--busy", type=int, default=0,
                        help="busy processes (python3 -c 'while True: pass', nice 0) beside "
                             "every run")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run every variant, priority and viewer setting this often")
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--diffusion-um2-per-s", type=float, default=1.0, help="D, um^2/s")
    parser.add_argument("--out", default=str(default_out("graph")),
                        help="results file (JSON), a new one under build/bench/ unless "
                             "named; an existing file is never overwritten")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    parser.add_argument("--replay", type=Path, metavar="PROFILE_DIR",
                        help="only print the last 50 ms before the loss from a run made "
                             "with DH_TRACKER_PROFILE=PROFILE_DIR, and exit")
    args = parser.parse_args()
    if args.replay is not None:
        return replay(args.replay)
    if Path(args.out).exists() and not args.force:
        parser.error(f"--out {args.out} exists; name another file or pass --force")
    priorities = [int(p) for p in args.priorities.split(",") if p.strip()]
    viewers = [v.strip() for v in args.viewer.split(",") if v.strip()]
    if not viewers or set(viewers) - {"off", "on"} or args.repeat < 1:
        parser.error(f"--viewer {args.viewer!r} --repeat {args.repeat}; expected off, on or "
                     "off,on and a repeat count >= 1")
    records = [v.strip() for v in args.record.split(",") if v.strip()]
    if not records or set(records) - {"off", "on"} or args.busy < 0:
        parser.error(f"--record {args.record!r} --busy {args.busy}; expected off, on or "
                     "off,on and a count >= 0")
    variants = [tuple(v.split(":")) for v in args.variants.split(",")]
    for v in variants:
        if not 2 <= len(v) <= 3 or v[0] not in LAYOUTS or v[1] not in ("events", "single") \
                or v[2:] not in ((), ("flat",)):
            parser.error(f"variant {':'.join(v)!r}; expected layout:executor[:flat] with a "
                         f"layout among {', '.join(LAYOUTS)} and executor events or single")
    results = {"nproc": os.cpu_count(), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                 time.gmtime()),
               "command": " ".join(sys.argv), "runs": []}
    floor = per_thread_floor()
    results["per_thread_floor_msamples_per_s"] = floor
    print(f"per-thread arithmetic floor: {floor or float('nan'):.1f} M photon samples/s "
          f"(bench_evaluator's; ~22 on the fast machine, ~12 on the slow one)", flush=True)
    reference = None
    if args.realtime_s > 0:
        reference = reference_episode(args.seed, args.realtime_s, args.diffusion_um2_per_s)
        results["reference_episode"] = reference
        print(f"reference runner (lockstep), seed {args.seed}: tracked "
              f"{reference['tracking_time_s']:.2f} s, E_xy {reference['error_xy_nm']:.1f} nm",
              flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for mode, duration in (("lockstep", args.lockstep_s), ("realtime", args.realtime_s)):
            if duration <= 0:
                continue
            for _, (layout, executor, *flat), priority, view, rec in (
                    (i, v, p, w, c) for i in range(args.repeat) for v in variants
                    for p in (priorities if mode == "realtime" else [0]) for w in viewers
                    for c in records):
                spy = args.py_spy if mode == "lockstep" else None
                r = run(layout, executor, mode, duration, Path(tmp), spy, nice=not flat,
                        priority=priority, seed=args.seed, diffusion=args.diffusion_um2_per_s,
                        viewer=view == "on", record=rec == "on", busy=args.busy)
                if mode == "realtime":
                    r["reference"] = reference
                results["runs"].append(r)
                print(summary_line(r), f"[load {r['loadavg_before']}; beside: "
                      f"{'; '.join(r['busiest_other_processes'][:2]) or 'nothing'}]",
                      flush=True)
                Path(args.out).parent.mkdir(parents=True, exist_ok=True)
                Path(args.out).write_text(json.dumps(results, indent=1))   # after each run
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

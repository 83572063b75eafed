"""Real time against its lockstep twin (not a test; prints numbers and writes JSON).

    python bench/bench_twin.py --diffusions 1,5,10 --seeds 0-19 --duration-s 30 \
        --estimators ml,halves --out bench/results/twin.json

For each (estimator, D, seed) it runs the plain real-time command
(``graph --clock-mode realtime --estimator E --diffusion-um2-per-s D --seed S``, the
layout's loop delay m and the shipped settings) and its twin, the same command in lockstep
with ``--loop-delay-scans m`` (the same params files; deterministic), and records each
one's tracking time T, E_xy and the real-time run's deadline misses. Per (estimator, D):
mean T of both, how many seeds give the same T (to one scan), deadline misses per 10^5
scans, and /proc/loadavg before and after. The twin equals real time up to its first
deadline miss (test/graph/test_twin.py); where the two differ, misses changed the episode.
Run it on a quiet machine for the numbers that matter, and state the load beside them;
``--busy N`` runs N busy processes (``python3 -c 'while True: pass'``, nice 0) beside each
real-time run (not beside the twin, which is deterministic). The JSON also records the
machine's per-thread floor (bench_graph's).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import (
    ROOT,
    bag_complete,
    bag_counts,
    busy_processes,
    load,
    out_path,
    per_thread_floor,
)
from benchlib import parser as bench_parser

GRAPH = ROOT / "install/dh_tracker_bringup/lib/dh_tracker_bringup/graph"
FIELDS = {"tracking_time_s": r"tracking time T_track \[s\]\s+([\d.]+)",
          "error_xy_nm": r"E_xy \[nm\]\s+([\d.naN]+)",
          "deadline_misses": r"deadline misses\s+(\d+)",
          "loop_delay_scans": r"loop delay m \[scans\]\s+(\d+)"}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


#: what the nodes log of their own output, to check a recording against
PUBLISHED = {"/photon_scan": r"episode \d+ ended after (\d+) scans",
             "/stage/command": r"(\d+) scans answered with a stage/command",
             "/stage/state": r"(\d+) stage/state messages published"}


def run_graph(mode: str, estimator: str, d: float, seed: int, duration_s: float,
              delay: int | None, timeout_s: float, record: Path | None = None) -> dict:
    """One episode of the graph command; the summary's numbers. With ``record``, the run
    is recorded there (``graph --record``) and the bag's loop topics are counted beside
    what the instrument, the tracker and the stage say they published (photon_scan: the
    episode's scans, to which the bag adds the lock-on scan's repeats)."""
    cmd = [str(GRAPH), "--clock-mode", mode, "--estimator", estimator,
           "--diffusion-um2-per-s", f"{d:g}", "--seed", str(seed),
           "--duration-s", f"{duration_s:g}", "--timeout-s", f"{timeout_s:g}"]
    if delay is not None:
        cmd += ["--loop-delay-scans", str(delay)]
    if record is not None:
        cmd += ["--record", str(record)]
    start = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s + 60)
    out = {"wall_s": time.monotonic() - start, "returncode": done.returncode}
    for key, pattern in FIELDS.items():
        match = re.search(pattern, done.stdout)
        out[key] = float(match.group(1)) if match else None
    if record is not None:
        log = done.stdout + done.stderr
        out["bag"] = bag_counts(record, {
            topic: int(m.group(1)) if (m := re.search(pattern, log)) else None
            for topic, pattern in PUBLISHED.items()})
        shutil.rmtree(record, ignore_errors=True)      # counted; 30 s of 2 kHz is ~20 MB
    return out


def main(argv: list[str] | None = None) -> int:
    parser = bench_parser(__doc__.splitlines()[0], "twin")
    parser.add_argument("--diffusions", default="1,5,10", help="D values, um^2/s")
    parser.add_argument("--seeds", default="0-19", help="seeds, e.g. 0-19 or 0,3,5")
    parser.add_argument("--duration-s", type=float, default=30.0, help="episode length, s")
    parser.add_argument("--estimators", default="ml,halves", help="estimator-controllers")
    parser.add_argument("--timeout-s", type=float, default=600.0,
                        help="wall-time limit per graph run, s")
    parser.add_argument("--record", action="store_true",
                        help="record each real-time run (graph --record, into a temporary "
                             "folder) and count its bag against the publishers")
    parser.add_argument("--busy", type=int, default=0,
                        help="busy processes beside each real-time run")
    args = parser.parse_args(argv)
    if not GRAPH.exists():
        print(f"bench_twin: {GRAPH} missing; run `make build`", file=sys.stderr)
        return 2
    floor = per_thread_floor()
    print(f"per-thread arithmetic floor: {floor or float('nan'):.1f} M photon samples/s; "
          f"{args.busy} busy processes beside each real-time run", flush=True)
    rows, summary = [], []
    bag_dir = Path(tempfile.mkdtemp(prefix="bench_twin_"))
    rate = 2000.0
    for estimator in [e.strip() for e in args.estimators.split(",") if e.strip()]:
        for d in [float(x) for x in args.diffusions.split(",")]:
            pairs = []
            for seed in _seeds(args.seeds):
                load0 = load()[0]
                with busy_processes(args.busy):
                    live = run_graph("realtime", estimator, d, seed, args.duration_s, None,
                                     args.timeout_s, bag_dir / f"{estimator}_{d:g}_{seed}"
                                     if args.record else None)
                m = int(live["loop_delay_scans"] or 1)
                twin = run_graph("lockstep", estimator, d, seed, args.duration_s, m,
                                 args.timeout_s)
                row = {"estimator": estimator, "d_um2_per_s": d, "seed": seed, "realtime": live,
                       "twin": twin, "load_before": load0, "load_after": load()[0]}
                rows.append(row)
                pairs.append(row)
                bag = "".join(f", {t} {c['in_bag']} in the bag of {c['published']}"
                              for t, c in live.get("bag", {}).items())
                print(f"{estimator} D={d:g} seed {seed}: real time T {live['tracking_time_s']} s"
                      f" ({live['deadline_misses']} misses{bag}), twin T "
                      f"{twin['tracking_time_s']} s, load {load0:.1f}->{row['load_after']:.1f}",
                      flush=True)
            ok = [p for p in pairs if p["realtime"]["tracking_time_s"] is not None
                  and p["twin"]["tracking_time_s"] is not None]
            scans = sum(p["realtime"]["tracking_time_s"] * rate for p in ok)
            misses = sum(p["realtime"]["deadline_misses"] or 0 for p in ok)
            s = {"estimator": estimator, "d_um2_per_s": d, "seeds": len(pairs), "complete": len(ok),
                 "mean_t_realtime_s": sum(p["realtime"]["tracking_time_s"] for p in ok)
                 / max(1, len(ok)),
                 "mean_t_twin_s": sum(p["twin"]["tracking_time_s"] for p in ok) / max(1, len(ok)),
                 "seeds_agreeing": sum(abs(p["realtime"]["tracking_time_s"]
                                           - p["twin"]["tracking_time_s"]) <= 1.0 / rate + 1e-9
                                       for p in ok),
                 "misses_per_1e5_scans": 1e5 * misses / scans if scans else None,
                 "bags_complete": (sum(bag_complete(p["realtime"].get("bag", {})) for p in pairs)
                                   if args.record else None),
                 "load_range": [min(p["load_before"] for p in pairs),
                                max(p["load_after"] for p in pairs)]}
            summary.append(s)
            print(json.dumps(s), flush=True)
    out = out_path(args, "twin")
    out.write_text(json.dumps({"summary": summary, "rows": rows, "argv": sys.argv,
                               "cpus": os.cpu_count(), "busy_processes": args.busy,
                               "per_thread_floor_msamples_per_s": floor}, indent=1))
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

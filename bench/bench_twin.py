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
Run it on a quiet machine for the numbers that matter, and state the load beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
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


def _load() -> float:
    return float(open("/proc/loadavg").read().split()[0])


def run_graph(mode: str, estimator: str, d: float, seed: int, duration_s: float,
              delay: int | None, timeout_s: float) -> dict:
    """One episode of the graph command; the summary's numbers."""
    cmd = [str(GRAPH), "--clock-mode", mode, "--estimator", estimator,
           "--diffusion-um2-per-s", f"{d:g}", "--seed", str(seed),
           "--duration-s", f"{duration_s:g}", "--timeout-s", f"{timeout_s:g}"]
    if delay is not None:
        cmd += ["--loop-delay-scans", str(delay)]
    start = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s + 60)
    out = {"wall_s": time.monotonic() - start, "returncode": done.returncode}
    for key, pattern in FIELDS.items():
        match = re.search(pattern, done.stdout)
        out[key] = float(match.group(1)) if match else None
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--diffusions", default="1,5,10", help="D values, um^2/s")
    parser.add_argument("--seeds", default="0-19", help="seeds, e.g. 0-19 or 0,3,5")
    parser.add_argument("--duration-s", type=float, default=30.0, help="episode length, s")
    parser.add_argument("--estimators", default="ml,halves", help="estimator-controllers")
    parser.add_argument("--timeout-s", type=float, default=600.0,
                        help="wall-time limit per graph run, s")
    parser.add_argument("--out", default="",
                        help="results file (default: a new build/bench/twin_<UTC time>.json)")
    args = parser.parse_args(argv)
    if not GRAPH.exists():
        print(f"bench_twin: {GRAPH} missing; run `make build`", file=sys.stderr)
        return 2
    rows, summary = [], []
    rate = 2000.0
    for estimator in [e.strip() for e in args.estimators.split(",") if e.strip()]:
        for d in [float(x) for x in args.diffusions.split(",")]:
            pairs = []
            for seed in _seeds(args.seeds):
                load0 = _load()
                live = run_graph("realtime", estimator, d, seed, args.duration_s, None,
                                 args.timeout_s)
                m = int(live["loop_delay_scans"] or 1)
                twin = run_graph("lockstep", estimator, d, seed, args.duration_s, m,
                                 args.timeout_s)
                row = {"estimator": estimator, "d_um2_per_s": d, "seed": seed, "realtime": live,
                       "twin": twin, "load_before": load0, "load_after": _load()}
                rows.append(row)
                pairs.append(row)
                print(f"{estimator} D={d:g} seed {seed}: real time T {live['tracking_time_s']} s"
                      f" ({live['deadline_misses']} misses), twin T {twin['tracking_time_s']} s,"
                      f" load {load0:.1f}->{row['load_after']:.1f}", flush=True)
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
                 "load_range": [min(p["load_before"] for p in pairs),
                                max(p["load_after"] for p in pairs)]}
            summary.append(s)
            print(json.dumps(s), flush=True)
    out = Path(args.out or ROOT / "build/bench" / time.strftime("twin_%Y%m%dT%H%M%SZ.json",
                                                               time.gmtime()))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"summary": summary, "rows": rows, "argv": sys.argv,
                               "cpus": os.cpu_count()}, indent=1))
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

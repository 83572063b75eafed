"""Does the machine take its CPUs away? Gaps in a spinning thread, one CPU busy and all.

    python bench/bench_cpu_gaps.py [--seconds 10] [--gap-us 200] [--rounds 2] [--out FILE]

A spinner process pinned to one CPU reads the monotonic clock in a tight loop for
``--seconds``; every interval between two reads longer than ``--gap-us`` is a gap: the
thread did not run. Two cases alternate, ``--rounds`` times each: **one**, a spinner on
CPU 0 while the other CPUs idle, and **all**, a spinner on every CPU at once (the real-time
loop keeps both CPUs of a 2-core machine ~85 % busy).

Per spinner it prints the gaps, their sum, how many were over 1 ms, the longest, and the
gaps' phase coherence at a period near 100 ms (R = |mean exp(2 pi i t / P)| at the best P
in 99.5-100.5 ms; n random phases give R ~ 1 / sqrt(n)): a host that limits a VM's CPU
time by a 100 ms accounting period (CFS bandwidth control) stops its vCPUs at a fixed
phase of that period. The spinner's nonvoluntary context switches (``/proc``) count what
the machine's own scheduler took; at SCHED_FIFO (``--priority``) nothing of the guest's
normal scheduling can take it, and the kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 50 ms a second by default) shows as gaps of
~50 ms once a second (counted apart: gaps of 20 ms or more).

Writes the numbers to --out (default: a new build/bench/cpu_gaps_<time>.json), with the
load before each case.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib

NAME = "cpu_gaps"


def spin(seconds: float, gap_ns: int) -> dict:
    """Spin for ``seconds``; every clock interval over ``gap_ns`` as (start, length) ns."""
    now = time.monotonic_ns
    t0 = prev = now()
    end = t0 + int(seconds * 1e9)
    starts: list[int] = []
    lengths: list[int] = []
    while True:
        t = now()
        if t - prev > gap_ns:
            starts.append(prev - t0)
            lengths.append(t - prev)
        if t > end:
            break
        prev = t
    status = Path("/proc/self/status").read_text().splitlines()
    switches = next(int(line.split()[1]) for line in status
                    if line.startswith("nonvoluntary_ctxt_switches"))
    return {"starts_ns": starts, "lengths_ns": lengths, "nonvoluntary_switches": switches}


def coherence(starts_s: list[float]) -> tuple[float, float]:
    """(R, P): the largest phase coherence of the gap starts over periods P of 99.5-100.5 ms
    (0.01 ms steps), and its period in ms."""
    if not starts_s:
        return 0.0, math.nan
    best = (0.0, math.nan)
    for step in range(101):
        period = 0.0995 + step * 1e-5
        c = sum(math.cos(2 * math.pi * t / period) for t in starts_s)
        s = sum(math.sin(2 * math.pi * t / period) for t in starts_s)
        r = math.hypot(c, s) / len(starts_s)
        if r > best[0]:
            best = (r, period * 1e3)
    return best


#: gaps this long are the kernel's real-time throttling (50 ms a second at SCHED_FIFO with
#: the default sched_rt_runtime_us), counted apart from the others
THROTTLE_MS = 20.0


def summary(raw: dict, seconds: float) -> dict:
    """The gaps under THROTTLE_MS (count, sum, ...) and those over it apart."""
    pairs = [(start * 1e-9, length * 1e-6)
             for start, length in zip(raw["starts_ns"], raw["lengths_ns"], strict=True)]
    throttled = [ms for _, ms in pairs if ms >= THROTTLE_MS]
    kept = [(t, ms) for t, ms in pairs if ms < THROTTLE_MS]
    lengths_ms = [ms for _, ms in kept]
    r, period = coherence([t for t, _ in kept])
    return {"gaps": len(lengths_ms), "gap_ms_total": round(sum(lengths_ms), 2),
            "throttled": len(throttled), "throttled_ms_total": round(sum(throttled), 2),
            "over_0_5_ms": sum(1 for v in lengths_ms if v > 0.5),
            "lost_fraction": round(sum(lengths_ms) * 1e-3 / seconds, 5),
            "over_1_ms": sum(1 for v in lengths_ms if v > 1.0),
            "longest_ms": round(max(lengths_ms, default=0.0), 2),
            "coherence_100ms": round(r, 2), "period_ms": round(period, 2),
            "random_coherence": round(1 / math.sqrt(len(lengths_ms)), 2) if lengths_ms else None,
            "nonvoluntary_switches": raw["nonvoluntary_switches"]}


def run_case(cpus: list[int], seconds: float, gap_us: float, priority: int) -> list[dict]:
    """One spinner process per CPU of ``cpus``, all at once."""
    procs = []
    for cpu in cpus:
        cmd = [sys.executable, __file__, "--role", "spin", "--cpu", str(cpu),
               "--seconds", str(seconds), "--gap-us", str(gap_us),
               "--priority", str(priority)]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True))
    out = []
    for cpu, proc in zip(cpus, procs, strict=True):
        stdout, _ = proc.communicate(timeout=seconds + 60)
        if proc.returncode != 0:
            raise SystemExit(f"bench_cpu_gaps: the spinner on CPU {cpu} failed "
                             f"(exit status {proc.returncode})")
        out.append({"cpu": cpu, **summary(json.loads(stdout), seconds)})
    return out


def main() -> None:
    p = benchlib.parser(__doc__.split("\n\n")[0], NAME)
    p.add_argument("--seconds", type=float, default=10.0, help="spin time per case, s")
    p.add_argument("--gap-us", type=float, default=200.0,
                   help="a clock interval longer than this is a gap, us")
    p.add_argument("--rounds", type=int, default=2, help="alternating rounds of both cases")
    p.add_argument("--priority", type=int, default=0,
                   help="SCHED_FIFO priority of the spinners (0: normal scheduling)")
    p.add_argument("--role", choices=["main", "spin"], default="main", help=argparse.SUPPRESS)
    p.add_argument("--cpu", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.seconds <= 0 or args.gap_us <= 0 or args.rounds < 1 or not 0 <= args.priority <= 99:
        p.error(f"--seconds {args.seconds:g} and --gap-us {args.gap_us:g} must be > 0, "
                f"--rounds {args.rounds} >= 1, --priority {args.priority} in 0..99")
    if args.role == "spin":
        os.sched_setaffinity(0, {args.cpu})
        if args.priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            except PermissionError:
                print(f"bench_cpu_gaps: SCHED_FIFO {args.priority} not permitted; the "
                      "spinner runs at normal scheduling", file=sys.stderr)
        print(json.dumps(spin(args.seconds, int(args.gap_us * 1e3))))
        return
    cpus = sorted(os.sched_getaffinity(0))
    out = benchlib.out_path(args, NAME)
    runs = []
    for rnd in range(args.rounds):
        for case, on in (("one", cpus[:1]), ("all", cpus)):
            before = benchlib.load()
            spinners = run_case(on, args.seconds, args.gap_us, args.priority)
            runs.append({"round": rnd, "case": case, "load_before": before,
                         "spinners": spinners})
            for s in spinners:
                print(f"{case:>3} (round {rnd}) CPU {s['cpu']}: {s['gaps']:4d} gaps, "
                      f"{s['gap_ms_total']:7.1f} ms ({100 * s['lost_fraction']:.2f} %), "
                      f"{s['over_1_ms']:3d} over 1 ms, longest {s['longest_ms']:6.2f} ms, "
                      f"coherence {s['coherence_100ms']:.2f} at {s['period_ms']:.2f} ms "
                      f"(random ~{s['random_coherence']}), "
                      f"{s['nonvoluntary_switches']} preemptions"
                      + (f", {s['throttled']} throttled ({s['throttled_ms_total']:.0f} ms)"
                         if s["throttled"] else "") + f"; load {before[0]}",
                      flush=True)
    out.write_text(json.dumps({"seconds": args.seconds, "gap_us": args.gap_us,
                               "priority": args.priority, "cpus": cpus, "runs": runs},
                              indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

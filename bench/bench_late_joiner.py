"""What a reader that joins late costs a transient-local writer at 2 kHz, per history depth.

    . ./env.sh && python bench/bench_late_joiner.py [--depths 1000,20000] [--trials 2]
        [--before-s 3] [--after-s 3] [--out FILE]

Each trial runs a writer process with stage/state's QoS (topics.STATE_PUBLISHER_QOS:
reliable, transient local) at one history depth: it publishes a PointStamped (packed CDR)
every 0.5 ms and times each ``publish`` call. After ``--before-s`` it starts a reader
process with the same QoS, as a recorder started by hand beside a running graph
subscribes (the recorder mirrors a writer's durability, as rosbag2 does). A late
transient-local reader is sent the writer's whole history; the table says how long the
writer's ``publish`` calls take before and after the join.

Why: stage/state's writer keeps 1000 samples (0.5 s). A real-time recorder more than 0.5 s
behind on it cannot be repaired and its bag lacks states (docs/performance.md); a deeper
history would repair it, if a late joiner does not then stall the loop's writer.

Prints a line per trial (publish p99.9 and max, us, before and after the join; what the
reader received) and writes them to --out (default: a new
build/bench/late_joiner_<time>.json) with the machine's load.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from benchlib import add_process_options, child_env, load, out_path, parser

TOPIC = "dh_bench_late_joiner"
PERIOD_S = 0.0005


def _qos(depth: int):
    import copy

    from dh_tracker_common import topics

    qos = copy.copy(topics.STATE_PUBLISHER_QOS)
    qos.depth = depth
    return qos


def reader(depth: int, seconds: float) -> None:
    """Subscribe, spin for ``seconds``, print how many samples came."""
    import rclpy
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common.dds import use_loopback_profile

    use_loopback_profile()
    rclpy.init()
    node = rclpy.create_node(f"late_reader_{os.getpid()}")
    got = [0]
    node.create_subscription(PointStamped, TOPIC, lambda _m: got.__setitem__(0, got[0] + 1),
                             _qos(depth), raw=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(f"received {got[0]}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def writer(depth: int, before_s: float, after_s: float) -> dict:
    """Publish every PERIOD_S; start the reader at ``before_s``; publish times per phase."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common.core.cdr import PointStampedPacker
    from dh_tracker_common.dds import use_loopback_profile

    use_loopback_profile()
    rclpy.init()
    node = rclpy.create_node("late_joiner_writer")
    pub = node.create_publisher(PointStamped, TOPIC, _qos(depth))
    data = PointStampedPacker("stage").pack(0, 0, 0.0, 0.0, 0.0)
    times, reader_proc = [], None
    t0 = time.monotonic()
    while (now := time.monotonic()) - t0 < before_s + after_s:
        pub.publish(data)
        times.append((now - t0, time.monotonic() - now))
        if reader_proc is None and now - t0 >= before_s:
            reader_proc = subprocess.Popen(
                [sys.executable, __file__, "--role", "reader", "--depths", str(depth),
                 "--after-s", str(after_s)], stdout=subprocess.PIPE, text=True)
        time.sleep(PERIOD_S)
    out, _ = reader_proc.communicate(timeout=60) if reader_proc else ("", "")
    node.destroy_node()
    rclpy.try_shutdown()
    t = np.array(times)
    stats = {}
    for phase, mask in (("before", (t[:, 0] > 1.0) & (t[:, 0] < before_s)),
                        ("after", t[:, 0] >= before_s)):
        us = t[mask, 1] * 1e6
        stats[phase] = {"publishes": int(us.size), "p99_9_us": float(np.percentile(us, 99.9)),
                        "max_us": float(us.max()), "over_10_ms": int((us > 1e4).sum())}
    received = [int(line.split()[1]) for line in out.splitlines() if line.startswith("received")]
    stats["reader_received"] = received[0] if received else None
    return stats


def main() -> None:
    p = parser(__doc__, "late_joiner")
    p.add_argument("--depths", default="1000,20000",
                   help="the writer's history depths, one set of trials each")
    p.add_argument("--trials", type=int, default=2, help="trials per depth (alternating)")
    p.add_argument("--before-s", type=float, default=3.0,
                   help="publishing time before the reader joins, s")
    p.add_argument("--after-s", type=float, default=3.0,
                   help="publishing time after the reader joins, s")
    add_process_options(p, ("reader", "writer"), default_domain=94)
    args = p.parse_args()
    try:
        depths = [int(d) for d in args.depths.split(",")]
    except ValueError:
        raise SystemExit(f"--depths {args.depths!r}: expected integers, e.g. 1000,20000") \
            from None
    if args.role == "reader":
        reader(depths[0], args.after_s + 1.0)
        return
    if args.role == "writer":
        print("stats " + json.dumps(writer(depths[0], args.before_s, args.after_s)),
              flush=True)
        return
    env = child_env(args.domain)
    out = out_path(args, "late_joiner")
    results = {"trials": [], "period_s": PERIOD_S, "before_s": args.before_s,
               "after_s": args.after_s, "load_before": load()}
    for i in range(args.trials):
        for depth in depths:
            done = subprocess.run([sys.executable, __file__, "--role", "writer", "--depths",
                                   str(depth), "--before-s", str(args.before_s),
                                   "--after-s", str(args.after_s)], env=env,
                                  capture_output=True, text=True,
                                  timeout=args.before_s + args.after_s + 120)
            lines = [ln for ln in done.stdout.splitlines() if ln.startswith("stats ")]
            if done.returncode or not lines:
                raise SystemExit(f"writer failed (rc {done.returncode}): "
                                 f"{done.stderr.strip()[-2000:]}")
            stats = json.loads(lines[0][len("stats "):])
            results["trials"].append({"depth": depth, **stats, "load": load()})
            b, a = stats["before"], stats["after"]
            print(f"trial {i + 1}, depth {depth}: publish p99.9 / max {b['p99_9_us']:.0f} / "
                  f"{b['max_us']:.0f} us before the join, {a['p99_9_us']:.0f} / "
                  f"{a['max_us']:.0f} us after ({a['over_10_ms']} calls over 10 ms); the "
                  f"reader received {stats['reader_received']}", flush=True)
    out.write_text(json.dumps(results, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

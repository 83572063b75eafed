"""How often one publish blocks for ~1/3 s, and for how long, with N subscriber processes.

    . ./env.sh && python bench/bench_publish_stall.py [--trials 10] [--subscribers 3]
        [--seconds 10] [--profile FILE] [--out FILE]

Each trial starts ``--subscribers`` processes (this script with ``--role subscriber``: a
reliable, depth-1, raw subscription to one topic, spun by rclpy), then this process's
publisher (the loop's QoS, topics.LOOP_QOS with depth 1000) publishes a PointStamped
every 0.5 ms for ``--seconds`` and times each ``publish`` call. A trial's *stalls* are the
calls that took longer than ``--stall-ms`` (their time into the trial and length).

Why: in the real-time graph the tracker's publish of stage/command once in a few runs
took 333 ms and the particle was lost. A dump of the stalled process (py-spy
``--native``) showed the publish waiting in Fast DDS 2.14's ``RTPSWriter::send_nts`` for
the participant's send lock. Fast DDS's shared-memory transport, when a participant
first sends to another participant's port, opens that port and checks that its
listeners are alive (``SharedMemGlobal::Port::healthy_check``); a listener idle in its
wait since the last watchdog verification fails the check, and the opener sleeps
``port_wait_timeout_ms`` = ``healthy_check_timeout_ms`` / 3 = 333 ms (the default 1000 ms)
before checking again, holding that lock. This benchmark reproduces it without the graph,
so that a transport setting (``--profile``, a Fast DDS XML file: e.g. a smaller
``<healthy_check_timeout_ms>`` in the SHM transport descriptor) can be compared with the
project's profile in the same run.

Prints one line per trial and a summary (trials with a stall, the stalls' lengths) and
writes them to --out (default: a new build/bench/publish_stall_<time>.json). The
machine's load is recorded.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from benchlib import add_process_options, child_env, load, out_path, parser

TOPIC = "dh_bench_publish_stall"


def subscriber(seconds: float) -> None:
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import ExternalShutdownException

    from dh_tracker_common.dds import use_loopback_profile
    from dh_tracker_common.params import queue_qos

    use_loopback_profile()
    rclpy.init()
    node = rclpy.create_node(f"stall_subscriber_{os.getpid()}")
    node.create_subscription(PointStamped, TOPIC, lambda _m: None, queue_qos(1), raw=True)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (ExternalShutdownException, KeyboardInterrupt):
        pass                                   # terminated by the trial: done
    rclpy.try_shutdown()


def publisher(seconds: float, stall_s: float, period_s: float = 0.0005
              ) -> list[tuple[float, float]]:
    """(time into the trial, s; length, s) of every publish call longer than stall_s."""
    import rclpy
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common.core.cdr import PointStampedPacker
    from dh_tracker_common.dds import use_loopback_profile
    from dh_tracker_common.params import queue_qos

    use_loopback_profile()
    rclpy.init()
    node = rclpy.create_node("stall_publisher")
    pub = node.create_publisher(PointStamped, TOPIC, queue_qos(1000))
    data = PointStampedPacker("stage").pack(0, 0, 0.0, 0.0, 0.0)
    stalls = []
    t0 = time.monotonic()
    while (now := time.monotonic()) - t0 < seconds:
        pub.publish(data)
        took = time.monotonic() - now
        if took > stall_s:
            stalls.append((now - t0, took))
        time.sleep(period_s)
    node.destroy_node()
    rclpy.try_shutdown()
    return stalls


def trial(args, env: dict) -> list[tuple[float, float]]:
    subs = []
    for i in range(args.subscribers):
        subs.append(subprocess.Popen(
            [sys.executable, __file__, "--role", "subscriber", "--seconds",
             str(args.seconds + 4)], env=env))
        if i == args.subscribers - 1:
            time.sleep(0.5)                 # the last one a little later, as a node starts
    time.sleep(0.5)
    done = subprocess.run([sys.executable, __file__, "--role", "publisher", "--seconds",
                           str(args.seconds), "--stall-ms", str(args.stall_ms)],
                          env=env, capture_output=True, text=True, timeout=args.seconds + 60)
    for s in subs:
        s.terminate()
    for s in subs:
        try:
            s.wait(10)
        except subprocess.TimeoutExpired:
            s.kill()
    lines = [line for line in done.stdout.splitlines() if line.startswith("stalls ")]
    if done.returncode or not lines:
        raise SystemExit(f"publisher failed (rc {done.returncode}): {done.stderr.strip()}")
    return [tuple(s) for s in json.loads(lines[0][len("stalls "):])]


def main() -> None:
    p = parser(__doc__, "publish_stall")
    p.add_argument("--trials", type=int, default=10, help="trials (each a fresh set of "
                   "processes)")
    p.add_argument("--subscribers", type=int, default=3, help="subscriber processes")
    p.add_argument("--seconds", type=float, default=10.0, help="publishing time per trial, s")
    p.add_argument("--stall-ms", type=float, default=20.0,
                   help="a publish call longer than this is a stall, ms")
    p.add_argument("--profile", default=None,
                   help="a Fast DDS XML profile to use instead of the project's loopback one")
    add_process_options(p, ("subscriber", "publisher"), default_domain=93)
    args = p.parse_args()
    if args.role == "subscriber":
        subscriber(args.seconds)
        return
    if args.role == "publisher":
        print("stalls " + json.dumps(publisher(args.seconds, args.stall_ms / 1e3)),
              flush=True)
        return
    if args.profile and not os.path.isfile(args.profile):
        raise SystemExit(f"--profile {args.profile}: no such file")
    env = child_env(args.domain, Path(args.profile) if args.profile else None)
    out = out_path(args, "publish_stall")
    results = {"trials": [], "subscribers": args.subscribers, "seconds": args.seconds,
               "stall_ms": args.stall_ms,
               "profile": args.profile or "the project's loopback profile",
               "load_before": load()}
    for i in range(args.trials):
        stalls = trial(args, env)
        results["trials"].append({"stalls": stalls, "load": load()})
        text = ", ".join(f"{1e3 * d:.0f} ms at {t:.2f} s" for t, d in stalls) or "none"
        print(f"trial {i + 1}/{args.trials}: publish stalls over {args.stall_ms:g} ms: "
              f"{text}", flush=True)
    hit = [t for t in results["trials"] if t["stalls"]]
    lengths = [d for t in hit for _, d in t["stalls"]]
    results["trials_with_a_stall"] = len(hit)
    summary = (f"{len(hit)} of {args.trials} trials had a publish stall"
               + (f" ({', '.join(f'{1e3 * d:.0f}' for d in lengths)} ms)" if lengths else ""))
    print(summary)
    out.write_text(json.dumps(results, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

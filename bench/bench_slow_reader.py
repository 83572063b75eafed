"""What a reader whose process stops for a while loses, with the project's Fast DDS
profile and with one of its shared-memory settings changed.

    . ./env.sh && python bench/bench_slow_reader.py [--trials 3] [--seconds 8]
        [--topics 3] [--stop-ms 600] [--stop-every-s 2]
        [--other healthy_check_timeout_ms=150] [--out FILE]

Each trial runs one writer process (``--topics`` topics from one participant, as the
loop's process publishes them, each a PointStamped of ~``--bytes`` at 2 kHz) and one reader
process (every topic, taken every 10 ms as the recorder takes them), both with the loop's
QoS (reliable, volatile, depth 20000). Every ``--stop-every-s`` the reader's process is
stopped (SIGSTOP) for ``--stop-ms``, as a process that gets no CPU on a busy
machine. Its shared-memory port queues what arrives meanwhile (up to the profile's
``port_queue_capacity``), and each queued descriptor holds a buffer of the writer's
segment. The other variant is the project's profile with one setting of its
shared-memory transport changed, ``--other NAME=VALUE``: ``healthy_check_timeout_ms=150``
(the default), or e.g. ``segment_size=524288`` (Fast DDS's own). A listener that has not
run for ``healthy_check_timeout_ms`` is taken for dead and its port re-created; a writer
whose reader has fallen behind by more than its segment holds invalidates buffers still
queued for that reader (Fast DDS warns "Buffer is being invalidated, segment_size may be
insufficient"), to be repaired from the writer's history.

A trial runs each variant once, one after the other, and reports the messages the reader
never got and the writer's slowest publish.

Prints one line per trial and variant and a summary, and writes them to --out (default:
a new build/bench/slow_reader_<time>.json). The machine's load is recorded.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import add_process_options, child_env, load, out_path, parser

RATE_HZ = 2000.0
TAKE_PERIOD_S = 0.01


def _topics(n: int) -> list[str]:
    return [f"dh_bench_slow_reader_{i}" for i in range(n)]


def writer(topics: int, seconds: float, size: int) -> dict:
    """Publish message k (its stamp's sec) on every topic at RATE_HZ; then stay up for the
    reader's repairs."""
    import rclpy
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common.dds import use_loopback_profile
    from dh_tracker_common.topics import LOOP_QOS

    use_loopback_profile()
    rclpy.init()
    node = rclpy.create_node("slow_reader_writer")
    pubs = [node.create_publisher(PointStamped, t, LOOP_QOS) for t in _topics(topics)]
    while min(p.get_subscription_count() for p in pubs) < 1:
        time.sleep(0.05)
    time.sleep(0.5)
    msg = PointStamped()
    msg.header.frame_id = "x" * max(0, size - 40)
    slowest, k, t0 = 0.0, 0, time.monotonic()
    while k < seconds * RATE_HZ:
        msg.header.stamp.sec = k
        for p in pubs:
            now = time.monotonic()
            p.publish(msg)
            slowest = max(slowest, time.monotonic() - now)
        k += 1
        delay = t0 + k / RATE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    time.sleep(3.0)                           # the reader's last repairs
    node.destroy_node()
    rclpy.try_shutdown()
    return {"published": k, "slowest_publish_s": slowest}


def reader(topics: int, seconds: float) -> dict:
    """Distinct messages received per topic, taken every TAKE_PERIOD_S."""
    import rclpy
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common.dds import use_loopback_profile
    from dh_tracker_common.topics import LOOP_QOS
    from dh_tracker_common.view import Tap

    use_loopback_profile()
    rclpy.init()
    node = rclpy.create_node("slow_reader_reader")
    tap = Tap(node)
    names = _topics(topics)
    for t in names:
        tap.subscribe(PointStamped, t, qos=LOOP_QOS)
    seen: dict[str, set[int]] = {t: set() for t in names}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for t in names:
            seen[t].update(m.header.stamp.sec for m in tap.take(t))
        time.sleep(TAKE_PERIOD_S)
    tap.destroy()
    node.destroy_node()
    rclpy.try_shutdown()
    return {t: len(s) for t, s in seen.items()}


def _result(proc: subprocess.Popen, what: str) -> dict:
    out, err = proc.communicate(timeout=60)
    lines = [line for line in out.splitlines() if line.startswith("result ")]
    if proc.returncode or not lines:
        raise SystemExit(f"{what} failed (rc {proc.returncode}): {err.strip()[-500:]}")
    return json.loads(lines[0][len("result "):])


def trial(args, env: dict) -> dict:
    common = ["--topics", str(args.topics), "--domain", str(args.domain)]
    rd = subprocess.Popen([sys.executable, __file__, "--role", "reader", "--seconds",
                           str(args.seconds + 6), *common], env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wr = subprocess.Popen([sys.executable, __file__, "--role", "writer", "--seconds",
                           str(args.seconds), "--bytes", str(args.bytes), *common], env=env,
                          text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(3.0)                           # both up, matched, publishing
    end = time.monotonic() + args.seconds - 2.0
    stops = 0
    while time.monotonic() < end:
        os.kill(rd.pid, signal.SIGSTOP)
        time.sleep(args.stop_ms / 1e3)
        os.kill(rd.pid, signal.SIGCONT)
        stops += 1
        time.sleep(args.stop_every_s)
    w = _result(wr, "writer")
    r = _result(rd, "reader")
    lost = sum(w["published"] - n for n in r.values())
    return {"published_per_topic": w["published"], "received": r, "lost": lost,
            "stops": stops, "slowest_publish_s": w["slowest_publish_s"], "load": load()}


def other_profile(other: str) -> Path:
    """A copy of the project's profile whose SHM transport has ``other`` (NAME=VALUE):
    the setting replaced, or added to the transport descriptor."""
    from dh_tracker_common.dds import PROFILE

    key, _, value = other.partition("=")
    if not re.fullmatch(r"[a-z_]+", key) or not value.isdigit():
        raise SystemExit(f"--other {other!r}: expected NAME=INTEGER, e.g. "
                         "healthy_check_timeout_ms=150")
    text = PROFILE.read_text()
    new, n = re.subn(rf"<{key}>\d+</{key}>", f"<{key}>{value}</{key}>", text)
    if n == 0:
        new, n = re.subn(r"(<type>SHM</type>)", rf"\1<{key}>{value}</{key}>", text)
    if n != 1:
        raise SystemExit(f"{PROFILE}: expected one shared-memory transport, found {n}")
    fd, path = tempfile.mkstemp(prefix="dh_bench_profile_", suffix=".xml")
    with os.fdopen(fd, "w") as f:
        f.write(new)
    return Path(path)


def main() -> None:
    p = parser(__doc__, "slow_reader")
    p.add_argument("--trials", type=int, default=3, help="trials (each variant once)")
    p.add_argument("--seconds", type=float, default=8.0, help="publishing time per run, s")
    p.add_argument("--topics", type=int, default=3, help="topics the writer publishes")
    p.add_argument("--bytes", type=int, default=280, help="size of each message, bytes")
    p.add_argument("--stop-ms", type=float, default=600.0,
                   help="how long the reader's process is stopped each time, ms")
    p.add_argument("--stop-every-s", type=float, default=2.0,
                   help="time between the reader's stops, s")
    p.add_argument("--other", default="healthy_check_timeout_ms=150",
                   help="the other variant's setting of the profile's shared-memory "
                   "transport, NAME=VALUE")
    add_process_options(p, ("reader", "writer"), default_domain=94)
    args = p.parse_args()
    if args.role == "reader":
        print("result " + json.dumps(reader(args.topics, args.seconds)), flush=True)
        return
    if args.role == "writer":
        print("result " + json.dumps(writer(args.topics, args.seconds, args.bytes)),
              flush=True)
        return
    other = other_profile(args.other)
    variants = {"project": child_env(args.domain), args.other: child_env(args.domain, other)}
    out = out_path(args, "slow_reader")
    results = {"args": {k: v for k, v in vars(args).items() if k not in ("out", "role")},
               "load_before": load(), "trials": []}
    try:
        for i in range(args.trials):
            row = {}
            for name, env in variants.items():
                r = row[name] = trial(args, env)
                print(f"trial {i + 1}/{args.trials} {name}: lost {r['lost']} of "
                      f"{r['published_per_topic'] * args.topics} messages over {r['stops']} "
                      f"stops of {args.stop_ms:g} ms, slowest publish "
                      f"{1e3 * r['slowest_publish_s']:.1f} ms, load {r['load'][0]:.1f}",
                      flush=True)
            results["trials"].append(row)
    finally:
        other.unlink()
    for name in variants:
        lost = [t[name]["lost"] for t in results["trials"]]
        print(f"{name}: lost {sum(lost)} messages in {len(lost)} trials "
              f"({sum(1 for n in lost if n)} trials lost any)")
    out.write_text(json.dumps(results, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

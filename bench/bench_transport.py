"""Cost of one publish -> callback between two processes, per message type and path.

    . ./env.sh && python bench/bench_transport.py [--seconds 5] [--rate-hz 2000]
        [--cases photon_scan:obj,photon_scan:raw,...] [--priority 0] [--out FILE]

For each case a fresh receiver process is started (this script with ``--role receiver``)
and two phases run at ``--rate-hz``, ``--seconds`` each:

* **one way**: this process publishes, the receiver takes each message in a callback (the
  project's EventsExecutor) or, with ``:poll``, drains the subscription every 10 ms from a
  timer (``take_message`` on a subscription outside the executor, the way a recorder or
  a supervisor that need every message but not at once can read). CPU time of both
  processes over the phase (``/proc``, every thread: rclpy, Fast DDS's listener threads)
  divided by the messages gives **per publish** (minus what this process's pacing loop
  alone costs, measured first) and **per delivery** (minus the receiver's idle CPU).
* **round trip**: this process publishes a message and waits for the receiver to publish
  it back (same type and path); the round trip's p50 / p99 / p99.9 / max. A round trip is
  two publishes and two deliveries: the floor of two hops of the loop.

A case is ``type:path[:poll]``: type ``photon_scan`` (dh_tracker_msgs/PhotonScan, 15
points, frame "stage"), ``point`` (geometry_msgs/PointStamped) or ``minimal``
(std_msgs/Empty, a plain type Fast DDS may deliver by data sharing); path ``obj`` (rclpy
message objects both sides) or ``raw`` (``publish(bytes)`` packed by
dh_tracker_common.core.cdr, ``create_subscription(..., raw=True)`` unpacked by it). The
QoS are the loop's: writer topics.LOOP_QOS, reader best-effort depth 1 (``:rel``: reliable
depth 20000, the supervisor's and a recorder's).

Prints one line per case and writes the numbers to --out (default: a new
build/bench/transport_<time>.json). Timings depend on the machine's load, which is
recorded; compare cases of one run only.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from array import array

from benchlib import cpu_seconds, load, out_path, parser

CASES = ("photon_scan:obj", "photon_scan:raw", "point:obj", "point:raw", "minimal:obj",
         "minimal:raw", "photon_scan:obj:rel", "photon_scan:raw:rel",
         "photon_scan:obj:rel:poll", "photon_scan:raw:rel:poll")
N_POINTS = 15


def _types(kind: str):
    from geometry_msgs.msg import PointStamped
    from std_msgs.msg import Empty

    from dh_tracker_msgs.msg import PhotonScan
    return {"photon_scan": PhotonScan, "point": PointStamped, "minimal": Empty}[kind]


class Source:
    """Builds message i of a case (reused message object or packed bytes)."""

    def __init__(self, kind: str, raw: bool) -> None:
        from rclpy.serialization import serialize_message

        from dh_tracker_common.core.cdr import PhotonScanPacker, PointStampedPacker
        self.kind, self.raw = kind, raw
        cls = _types(kind)
        self.msg = cls()
        angles = [2 * math.pi * j / N_POINTS for j in range(N_POINTS)]
        if kind == "photon_scan":
            self.msg.header.frame_id = "stage"
            self.msg.angles = array("d", angles)
            self.msg.radius, self.msg.dwell_time = 1.2e-6, 1 / 2000 / N_POINTS
            self.packer = PhotonScanPacker("stage", angles, 1.2e-6, 1 / 2000 / N_POINTS)
        elif kind == "point":
            self.msg.header.frame_id = "stage"
            self.packer = PointStampedPacker("stage")
        else:
            self.empty = serialize_message(self.msg)
        self.counts = [(j * 7) % 23 for j in range(N_POINTS)]

    def make(self, i: int):
        sec, nanosec = divmod(i * 500_000, 1_000_000_000)
        if self.kind == "photon_scan":
            if self.raw:
                return self.packer.pack(sec, nanosec, i, 0, (1e-9 * i, 0.0, 0.0), self.counts)
            m = self.msg
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
            m.scan_index = i
            m.centre.x = 1e-9 * i
            m.counts = array("I", self.counts)
            return m
        if self.kind == "point":
            if self.raw:
                return self.packer.pack(sec, nanosec, 1e-9 * i, 0.0, 0.0)
            m = self.msg
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
            m.point.x = 1e-9 * i
            return m
        return self.empty if self.raw else self.msg


def _read(kind: str, raw: bool, msg) -> int:
    """What a loop callback reads of a message (its fields; a sum of the counts)."""
    from dh_tracker_common.core.cdr import unpack_photon_scan, unpack_point_stamped
    if kind == "photon_scan":
        if raw:
            v = unpack_photon_scan(msg)
            return v.scan_index + sum(v.counts)
        return msg.scan_index + sum(msg.counts)
    if kind == "point":
        if raw:
            return int(unpack_point_stamped(msg).x * 1e9)
        return int(msg.point.x * 1e9)
    return 0


def _qos(reliable: bool):
    from dh_tracker_common import topics
    from dh_tracker_common.params import queue_qos
    return (queue_qos(20000) if reliable else queue_qos(1, best_effort=True)), topics.LOOP_QOS


def receiver(case: str, n: int) -> None:
    """The other process: count one-way messages, echo round-trip ones; print JSON."""
    import rclpy
    from rclpy.task import Future

    from dh_tracker_common.params import make_executor
    from dh_tracker_common.realtime import configure_process
    configure_process(name="receiver")
    kind, path, *flags = case.split(":")
    raw, reliable, poll = path == "raw", "rel" in flags, "poll" in flags
    rclpy.init()
    node = rclpy.create_node("bench_receiver")
    cls = _types(kind)
    sub_qos, pub_qos = _qos(reliable)
    state = {"oneway": 0, "echo": 0, "t_first": None, "t_last": None, "sum": 0}
    done = Future()
    me = os.getpid()

    def on_oneway(msg) -> None:
        state["sum"] += _read(kind, raw, msg)
        state["oneway"] += 1
        if state["t_first"] is None:
            state["t_first"] = cpu_seconds(me)
            state["w_first"] = time.monotonic()

    def on_mark(_msg) -> None:
        # the one-way phase is over (sent 0.3 s after its last message)
        state["t_last"] = cpu_seconds(me)
        state["w_last"] = time.monotonic()

    if poll:
        # outside the executor: nothing wakes this process's executor per message
        hidden = rclpy.create_node("bench_receiver_poll")
        sub = hidden.create_subscription(cls, "bench/oneway", on_oneway, sub_qos, raw=raw)

        def drain() -> None:
            while True:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    return
                on_oneway(taken[0])
        node.create_timer(0.01, drain)
    else:
        node.create_subscription(cls, "bench/oneway", on_oneway, sub_qos, raw=raw)
    pong = node.create_publisher(cls, "bench/pong", pub_qos)

    def on_ping(msg) -> None:
        _read(kind, raw, msg)
        pong.publish(msg)
        state["echo"] += 1

    node.create_subscription(cls, "bench/ping", on_ping, sub_qos, raw=raw)
    node.create_subscription(_types("minimal"), "bench/mark", on_mark, pub_qos)
    node.create_subscription(_types("minimal"), "bench/stop", lambda _m: done.set_result(1),
                             pub_qos)
    executor = make_executor()
    executor.add_node(node)
    # idle CPU rate: 1 s with nothing to receive
    executor.spin_once(0.0)
    c0, w0 = cpu_seconds(me), time.monotonic()
    executor.spin_until_future_complete(Future(), 1.0)
    state["idle_cpu_per_s"] = (cpu_seconds(me) - c0) / (time.monotonic() - w0)
    print("READY", flush=True)
    executor.spin_until_future_complete(done, 600.0)
    print(json.dumps(state), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _pace(n: int, period_ns: int, action) -> None:
    t0 = time.monotonic_ns()
    for i in range(n):
        wait = t0 + i * period_ns - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        action(i)


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def run_case(case: str, seconds: float, rate_hz: float, pacing_cpu_per_msg: float) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    kind, path, *flags = case.split(":")
    raw = path == "raw"
    n = max(10, int(seconds * rate_hz))
    period = int(1e9 / rate_hz)
    child = subprocess.Popen([sys.executable, __file__, "--role", "receiver", "--case", case,
                              "--n", str(n)], stdout=subprocess.PIPE, text=True)
    node = rclpy.create_node("bench_sender")
    cls = _types(kind)
    sub_qos, pub_qos = _qos("rel" in flags)
    oneway = node.create_publisher(cls, "bench/oneway", pub_qos)
    ping = node.create_publisher(cls, "bench/ping", pub_qos)
    stop = node.create_publisher(_types("minimal"), "bench/stop", pub_qos)
    mark = node.create_publisher(_types("minimal"), "bench/mark", pub_qos)
    answered = threading.Event()
    node.create_subscription(cls, "bench/pong", lambda _m: answered.set(), sub_qos, raw=raw)
    # rclpy's EventsExecutor spun from a second thread missed the answers here; this side
    # waits in a SingleThreadedExecutor (the receiver, measured, uses the project's).
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    assert child.stdout is not None
    child.stdout.readline()                       # READY
    deadline = time.monotonic() + 20
    while min(p.get_subscription_count() for p in (oneway, ping, stop, mark)) < 1 \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)                               # matched both ways
    source = Source(kind, raw)
    me = os.getpid()
    publish = oneway.publish

    _log(f"{case}: matched, one way")
    c0, w0 = cpu_seconds(me), time.monotonic()
    _pace(n, period, lambda i: publish(source.make(i)))
    send_cpu, send_wall = cpu_seconds(me) - c0, time.monotonic() - w0
    time.sleep(0.3)
    mark.publish(_types("minimal")())
    time.sleep(0.2)
    rtt: list[float] = []

    def round_trip(i: int) -> None:
        answered.clear()
        t = time.perf_counter_ns()
        ping.publish(source.make(i))
        if answered.wait(0.1):
            rtt.append((time.perf_counter_ns() - t) / 1000)

    n_rt = max(10, n // 2)
    _log(f"{case}: round trips")
    c1 = cpu_seconds(me)
    _pace(n_rt, period, round_trip)
    rt_cpu = cpu_seconds(me) - c1
    _log(f"{case}: {len(rtt)} of {n_rt} round trips; stopping the receiver")
    stop.publish(_types("minimal")())
    out, _ = child.communicate(timeout=30)
    state = json.loads(out.strip().splitlines()[-1])
    executor.shutdown(0.5)
    node.destroy_node()
    got = state["oneway"]
    recv_cpu = None
    if state.get("t_last") is not None and got > 1:
        window = state["w_last"] - state["w_first"]
        recv_cpu = (state["t_last"] - state["t_first"] - state["idle_cpu_per_s"] * window) \
            / (got - 1)   # the first message's own cost is outside the window
    return {
        "case": case, "messages": n, "received": got, "lost": n - got,
        "send_wall_s": round(send_wall, 3),
        "publish_us": round((send_cpu / n - pacing_cpu_per_msg) * 1e6, 1),
        "delivery_us": None if recv_cpu is None else round(recv_cpu * 1e6, 1),
        "receiver_idle_cpu_percent": round(100 * state["idle_cpu_per_s"], 2),
        "round_trips": len(rtt), "round_trip_lost": n_rt - len(rtt),
        "round_trip_us": {"p50": round(_pct(rtt, 0.5), 1), "p99": round(_pct(rtt, 0.99), 1),
                          "p99.9": round(_pct(rtt, 0.999), 1),
                          "max": round(max(rtt), 1) if rtt else None},
        "sender_cpu_per_round_trip_us": round((rt_cpu / n_rt - pacing_cpu_per_msg) * 1e6, 1),
        "load": load(),
    }


def main() -> None:
    p = parser(__doc__.split("\n\n")[0], "transport")
    p.add_argument("--seconds", type=float, default=5.0, help="length of each phase, s")
    p.add_argument("--rate-hz", type=float, default=2000.0, help="messages per second")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated cases")
    p.add_argument("--priority", type=int, default=0,
                   help="SCHED_FIFO priority of both processes (0: normal scheduling)")
    p.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: as set)")
    p.add_argument("--role", default="sender", help=argparse_suppress())
    p.add_argument("--case", default="", help=argparse_suppress())
    p.add_argument("--n", type=int, default=0, help=argparse_suppress())
    args = p.parse_args()
    from dh_tracker_common.dds import use_loopback_profile
    use_loopback_profile()
    if args.role == "receiver":
        receiver(args.case, args.n)
        return
    if args.domain is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    if args.priority:
        os.environ["DH_TRACKER_REALTIME_PRIORITY"] = str(args.priority)
    cases = [c for c in args.cases.split(",") if c]
    for case in cases:
        kind, path, *flags = case.split(":")
        if kind not in ("photon_scan", "point", "minimal") or path not in ("obj", "raw") \
                or not set(flags) <= {"rel", "poll"}:
            p.error(f"case {case!r}: expected type:path[:rel][:poll] with type photon_scan, "
                    "point or minimal and path obj or raw")
    import rclpy

    from dh_tracker_common.realtime import configure_process
    configure_process(name="sender")
    rclpy.init()
    me = os.getpid()
    n = max(10, int(args.seconds * args.rate_hz))
    c0 = cpu_seconds(me)
    _pace(n, int(1e9 / args.rate_hz), lambda i: None)
    pacing = (cpu_seconds(me) - c0) / n
    results = {"rate_hz": args.rate_hz, "seconds": args.seconds, "priority": args.priority,
               "pacing_cpu_per_msg_us": round(pacing * 1e6, 1), "load_before": load(),
               "cases": []}
    print(f"pacing loop alone: {pacing * 1e6:.1f} us CPU per message; load {load()}")
    print(f"{'case':26s} {'publish':>8s} {'delivery':>9s} {'lost':>5s}  "
          f"round trip p50 / p99 / p99.9 / max (us)")
    for case in cases:
        r = run_case(case, args.seconds, args.rate_hz, pacing)
        results["cases"].append(r)
        rt = r["round_trip_us"]
        print(f"{case:26s} {r['publish_us']:7.1f}us {r['delivery_us'] or float('nan'):8.1f}us "
              f"{r['lost']:5d}  {rt['p50']} / {rt['p99']} / {rt['p99.9']} / {rt['max']}"
              f"  (load {r['load'][0]})", flush=True)
    rclpy.try_shutdown()
    path = out_path(args, "transport")
    path.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {path}")


def argparse_suppress() -> str:
    import argparse
    return argparse.SUPPRESS


if __name__ == "__main__":
    main()

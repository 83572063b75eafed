"""The live view on a running graph: `graph --viewer --foxglove PORT --record BAG --plot PNG`.

A WebSocket client (the `websockets` package) speaks the Foxglove protocol to the graph's
foxglove server: it sees the viewer's channels advertised, subscribes, and receives
MarkerArray messages (CDR, decoded here) at the display rate. The viewer's topics are in
the graph (what `ros2 topic list` shows) and in the bag, and the figure is written.
"""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import struct
import subprocess
import time

import pytest
import yaml
from conftest import INSTALL
from geometry_msgs.msg import PointStamped, Vector3Stamped

from dh_tracker_bag.core import BagReader
from dh_tracker_common import topics, view
from dh_tracker_msgs.msg import PhotonScan

websockets = pytest.importorskip("websockets")

GRAPH = INSTALL / "dh_tracker_bringup/lib/dh_tracker_bringup/graph"
DURATION_S = 4
RATE_HZ = 20.0
WINDOW_S = 3.0
#: allowed delivery lag of a message (viewer -> bridge -> client, nice-10 processes on a
#: loaded machine): messages published up to this long before a window may land in it
LAG_S = 1.0
MARKER_TOPICS = ("/" + view.TRACKER_MARKERS, "/" + view.SIM_MARKERS)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def watch(port: int, deadline_s: float) -> dict:
    """Connect (retrying while the server starts), wait for the marker channels, subscribe,
    and listen until each channel has been heard for WINDOW_S (+ 2 LAG_S) after its own
    first message; returns what was seen. Each channel's window starts with its own first
    message: the two viewers are nice-10 processes beside a lockstep graph that takes both
    cores, and one of them can start seconds after the other (one clean-clone run saw
    /viewer/tracker begin after a window anchored at /viewer/sim's first message had
    closed, while the bag recorded 497 of its messages). A window can then outlast the
    episode: when the graph ends, the server closes the connection and what was seen is
    returned (a clean-clone run failed on the close)."""
    end = time.monotonic() + deadline_s
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}",
                                          subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.2)
    seen: dict = {"channels": {}, "times": {}, "payloads": {}, "server": None, "errors": []}
    async with ws:
        subscribed: dict[int, str] = {}
        window_end: dict[str, float] = {}
        while time.monotonic() < end and not (
                len(window_end) == len(MARKER_TOPICS)
                and time.monotonic() > max(window_end.values())):
            try:
                frame = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            except websockets.exceptions.ConnectionClosed:
                break                # the graph ended (its episode is over): what was seen
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "serverInfo":
                    seen["server"] = op
                elif op["op"] == "status" and op.get("level") == 2:    # e.g. unknown channel
                    seen["errors"].append(op["message"])
                elif op["op"] == "advertise":
                    for ch in op["channels"]:
                        seen["channels"][ch["topic"]] = ch
                    if all(t in seen["channels"] for t in MARKER_TOPICS) and not subscribed:
                        subs = [{"id": i, "channelId": seen["channels"][t]["id"]}
                                for i, t in enumerate(MARKER_TOPICS)]
                        subscribed = {i: t for i, t in enumerate(MARKER_TOPICS)}
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            assert frame[0] == 1                       # opcode: message data
            sub_id, log_time_ns = struct.unpack_from("<IQ", frame, 1)
            topic = subscribed[sub_id]
            if topic not in window_end:     # a little longer than the counted window
                window_end[topic] = time.monotonic() + WINDOW_S + 2 * LAG_S
            seen["times"].setdefault(topic, []).append(log_time_ns * 1e-9)
            seen["payloads"][topic] = bytes(frame[13:])
    return seen


def test_live_view_over_foxglove_in_the_graph_and_in_the_bag(graph, tmp_path):
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    port, bag, png = free_port(), tmp_path / "run", tmp_path / "run.png"
    rates = tmp_path / "rates.yaml"
    rates.write_text(yaml.safe_dump({n: {"ros__parameters": {"display_rate_hz": RATE_HZ}}
                                     for n in ("tracker_viewer", "sim_viewer")}))
    log = open(tmp_path / "graph.log", "w")
    # The loop in one process (`single`) takes one core in lockstep and leaves the other to
    # the viewers, the bridge and the recorder (nice 10, off the loop).
    proc = subprocess.Popen([str(GRAPH), "--duration-s", str(DURATION_S), "--layout", "single",
                             "--viewer", "--foxglove",
                             str(port), "--record", str(bag), "--plot", str(png),
                             "--params-file", str(rates), "--timeout-s", "150"],
                            env=graph.env, stdout=log, stderr=subprocess.STDOUT)
    try:
        seen = asyncio.run(watch(port, deadline_s=90))
        listed = {name for name, _ in graph.node.get_topic_names_and_types()}
        proc.wait(160)
    finally:
        if proc.poll() is None:          # SIGINT: the graph stops its nodes, then exits
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    out = (tmp_path / "graph.log").read_text()
    assert proc.returncode == 0, out[-3000:]
    assert seen["server"] is not None
    # one subscription each, as Foxglove's panels make it: the bridge starts its server once
    # its channels exist, so none is refused (bench/bench_foxglove_connect.py)
    assert seen["errors"] == [], seen["errors"]
    for topic in MARKER_TOPICS:
        ch = seen["channels"][topic]
        assert (ch["encoding"], ch["schemaEncoding"]) == ("cdr", "ros2msg")
        assert ch["schemaName"] == "visualization_msgs/msg/MarkerArray"
        # messages the bridge logged in WINDOW_S from the first: the display timer
        # publishes at most RATE_HZ (the 2 kHz scans are decimated to it), and up to LAG_S
        # of earlier ticks may arrive late into the window. No lower bound tied to the rate:
        # the viewers run at nice 10 so that the loop wins the CPU, and on a loaded 2-core
        # machine (load 17 measured beside this test) they got ~1 tick per second; the
        # stream must keep coming (at least 2 in the window).
        times = seen["times"].get(topic, [])
        assert times, (topic, out[-2000:])
        n = sum(1 for t in times if t < times[0] + WINDOW_S)
        assert 2 <= n <= RATE_HZ * (WINDOW_S + LAG_S) + 1, (topic, n)
        markers = deserialize_message(seen["payloads"][topic], MarkerArray).markers
        assert all(m.header.frame_id == view.FRAME_ID for m in markers)
    names = {m.ns for m in deserialize_message(seen["payloads"][MARKER_TOPICS[0]],
                                               MarkerArray).markers}
    assert {"scan_centre", "scan_centre_trail", "scan_points", "tracker_text"} <= names
    assert {"/" + t for t in view.VIEW_TOPICS} - {"/" + view.LOOP} <= listed
    with BagReader(bag) as reader:
        counts = {t.topic: t.count for t in reader.topics()}
        duration_s = reader.duration_ns * 1e-9
    # the bag's span is from its first to its last arrival, and a viewer's first messages
    # can arrive up to LAG_S late (so published before the span began)
    for topic in MARKER_TOPICS + ("/viewer/error", "/viewer/lobe_counts"):
        assert 0 < counts[topic] <= RATE_HZ * (duration_s + LAG_S) + 2, (topic, counts[topic])
    # the lockstep instrument waits for the recorder's reader: the loop is in the bag whole
    # (a recorder whose shared-memory port had been re-created once stopped receiving
    # 5,241 scans in, while the test went on passing)
    scans = int(DURATION_S * 2000)
    assert counts["/photon_scan"] == counts["/stage/command"] == scans, counts
    assert png.stat().st_size > 50_000 and f"wrote {png}" in out


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


async def _advertised(port: int, timeout_s: float = 10.0) -> set[str]:
    """The topics advertised to a client that has just connected."""
    topics_seen: set[str] = set()
    async with await websockets.connect(f"ws://127.0.0.1:{port}",
                                        subprotocols=["foxglove.sdk.v1"]) as ws:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not topics_seen:
            frame = await asyncio.wait_for(ws.recv(), timeout_s)
            op = json.loads(frame) if isinstance(frame, str) else {}
            if op.get("op") == "advertise":
                topics_seen = {ch["topic"] for ch in op["channels"]}
    return topics_seen


def test_the_foxglove_server_listens_once_every_topic_has_its_channel(graph):
    """A client that connects while foxglove-sdk adds channels can have its subscription
    refused (bench/bench_foxglove_connect.py): the bridge starts its server only once
    every served topic has a channel (or serve_after_s later)."""
    from std_msgs.msg import String

    port, first, second = free_port(), "/dh_test_fg_first", "/dh_test_fg_second"
    graph.node.create_publisher(String, first, 10)
    bridge = graph.start("foxglove", port=port, topics=f"{first},{second}",
                         serve_after_s=600.0, discovery_period_s=0.05)
    graph.wait_for(lambda: f"serving {first}" in graph.log("foxglove"), 60,
                   f"the bridge's channel for {first}")
    time.sleep(0.3)                       # a few discovery rounds more: still one of two
    assert not _listening(port), "the server listens before every channel exists"
    graph.node.create_publisher(String, second, 10)
    graph.wait_for(lambda: _listening(port), 60, "the server, once both channels exist")
    assert asyncio.run(_advertised(port)) == {first, second}
    assert bridge.poll() is None, graph.log("foxglove")[-2000:]


def test_the_sim_viewer_from_the_seed_shows_the_ground_truth(graph):
    """truth_from_seed (real time's setting, here in a lockstep graph, which publishes the
    ground truth to compare with): the sim_viewer's particle, regenerated from the
    episode's seed and loop/timing's scan centres, is the instrument's ground truth.
    Every viewer/error it publishes is particle - scan centre at the scan it is stamped
    with."""
    graph.listen(PointStamped, topics.GROUND_TRUTH, topics.LOOP_QOS)
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(Vector3Stamped, view.ERROR, view.VIEW_QOS)
    graph.start("sim_viewer", truth_from_seed=True, display_rate_hz=50.0)
    # viewer/error is volatile: this test's reader must know the viewer's writer before the
    # episode (a short one) starts
    graph.wait_for(lambda: graph.node.count_publishers("/" + view.ERROR) >= 1, 60,
                   "the sim_viewer's viewer/error")
    # photon_scan: tracker, supervisor, this test; loop/timing: the sim_viewer (scan 0's
    # batch carries the particle's start) and the supervisor, which reads it too: waiting
    # for one reader let the episode start once the supervisor's was matched, before the
    # sim_viewer's, and the sim_viewer never saw scan 0 (no particle, nothing published)
    n_scans = 2000
    # the loop's nodes in one process (the container exits when the instrument is done)
    loop = graph.start_container(("stage", "tracker", "supervisor", "instrument"),
                                 instrument=dict(episode_duration_s=n_scans / 2000.0,
                                                 min_scan_subscribers=3,
                                                 min_timing_subscribers=2))
    graph.wait_for(lambda: loop.poll() is not None, 120, "the episode's end")
    assert loop.returncode == 0, graph.log("stage+tracker+supervisor+instrument")[-2000:]
    graph.wait_for(lambda: len(graph.received(topics.PHOTON_SCAN)) >= n_scans, 30,
                   "every scan at this test's reader")
    stamp = lambda h: h.stamp.sec * 10**9 + h.stamp.nanosec  # noqa: E731
    truths = {stamp(m.header): m.point for m in graph.received(topics.GROUND_TRUTH)}
    centres = {stamp(m.header): m.centre for m in graph.received(topics.PHOTON_SCAN)}
    errors = graph.received(view.ERROR)
    # the viewer ticks at 50 Hz over a 1 s episode; on a loaded machine, a few ticks at least
    assert len(errors) >= 3, graph.log("sim_viewer")[-2000:]
    for e in errors:
        t, c = truths[stamp(e.header)], centres[stamp(e.header)]
        assert (e.vector.x, e.vector.y, e.vector.z) == pytest.approx(
            (t.x - c.x, t.y - c.y, t.z - c.z), abs=1e-15)

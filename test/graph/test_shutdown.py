"""How the graph ends: the instrument's process (whose exit ends `ros2 launch` and the
`graph` command) exits only once the supervisor has published the last episode's result,
even when the supervisor has fallen behind the loop; and a node process's DDS participant
comes down inside the bound on its teardown."""

from __future__ import annotations

import ast
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dh_tracker_common import dds, topics
from dh_tracker_msgs.msg import EpisodeResult
from dh_tracker_sim.instrument_node import ACK_TIMEOUT_S


def udp_only_profile(folder: Path) -> Path:
    """The project's loopback profile without its shared-memory transport (UDPv4 on
    127.0.0.1 only)."""
    text = dds.PROFILE.read_text()
    users = re.search(r"<userTransports>.*?</userTransports>", text, re.S)
    assert users and "<transport_id>dh_tracker_shm</transport_id>" in users.group(0)
    path = folder / "fastdds_udp_loopback.xml"
    path.write_text(text[:users.start()] + users.group(0).replace(
        "<transport_id>dh_tracker_shm</transport_id>", "") + text[users.end():])
    return path


def test_the_instrument_exits_only_after_the_supervisor_reported(graph, tmp_path):
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    for name in ("stage", "tracker"):
        graph.start(name)
    # The supervisor is stopped below with its DDS threads, for longer than Fast DDS's
    # shared-memory healthy check (1 s): its listener is then taken for dead, its port
    # re-created, and a process stopped that long at times never receives again
    # (fastdds_loopback.xml; docs/performance.md, "A reader that gets no CPU"). That is
    # Fast DDS's behaviour, not what this test checks: the supervisor takes its messages
    # over UDP, which the writers repair once it runs again.
    profile = str(udp_only_profile(tmp_path))
    graph.start("supervisor", env=dict.fromkeys(dds.PROFILE_VARS, profile) | {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"})
    instrument = graph.start("instrument", seed=3, episode_duration_s=0.5)
    supervisor = graph.procs["supervisor"]
    graph.wait_for(lambda: "episode 0 started" in graph.log("instrument"), 60,
                   "the episode's start")
    # (the profile is in effect: the supervisor has no shared-memory port mapped)
    assert "fastrtps_port" not in Path(f"/proc/{supervisor.pid}/maps").read_text()
    # The supervisor falls behind: it takes no scan (and acknowledges none) until resumed.
    supervisor.send_signal(signal.SIGSTOP)
    try:
        graph.wait_for(lambda: "episode 0 ended" in graph.log("instrument"), 60,
                       "the episode's end")
        # Unacknowledged messages hold the instrument ACK_TIMEOUT_S at most; past that it
        # used to exit, and a launch that ends with it stopped the supervisor unreported.
        time.sleep(ACK_TIMEOUT_S + 2.0)
        assert instrument.poll() is None, graph.log("instrument")[-2000:]
        assert not graph.received(topics.EPISODE_RESULT)
    finally:
        supervisor.send_signal(signal.SIGCONT)
    graph.wait_for(lambda: graph.received(topics.EPISODE_RESULT), 60, "the episode result")
    graph.wait_for(lambda: instrument.poll() is not None, 60, "the instrument's exit")
    assert instrument.returncode == 0, graph.log("instrument")[-2000:]
    results = graph.received(topics.EPISODE_RESULT)
    assert [(r.episode_index, r.seed) for r in results] == [(0, 3)]
    assert "exiting without it" not in graph.log("instrument")


def test_a_second_signal_during_the_clean_up_still_exits_with_status_0(graph):
    """`ros2 launch` on Ctrl-C: SIGINT to every process, SIGTERM 5 s later to those still
    running. Here the tracker is still in its clean-up (waiting for a stage that does not
    acknowledge its last commands) when the SIGTERM comes: it exits 0, no traceback."""
    for name in ("stage", "tracker", "supervisor"):
        graph.start(name)
    graph.start("instrument", episode_duration_s=1000.0)
    graph.wait_for(lambda: "episode 0 started" in graph.log("instrument"), 60,
                   "the episode's start")
    stage, tracker = graph.procs["stage"], graph.procs["tracker"]
    stage.send_signal(signal.SIGSTOP)
    try:
        time.sleep(1.0)            # the instrument re-sends its scan, the tracker answers it
        tracker.send_signal(signal.SIGINT)
        time.sleep(1.0)            # the tracker waits for the stopped stage's acknowledgements
        tracker.send_signal(signal.SIGTERM)
        tracker.wait(30)
    finally:
        stage.send_signal(signal.SIGCONT)
    graph.stop()
    for name, proc in graph.procs.items():
        assert proc.returncode == 0, (name, proc.returncode, graph.log(name)[-2000:])
        assert "Traceback" not in graph.log(name), graph.log(name)[-2000:]


def test_an_end_request_names_its_episode(graph):
    """The supervisor asks the instrument to end a lost episode by its index: a request for
    an episode that already ended on its own (a loss found late) is refused and the
    running episode goes on; the right index ends it."""
    from dh_tracker_msgs.srv import EndEpisode

    graph.start("stage")
    graph.start("instrument", episode_duration_s=1000.0, min_scan_subscribers=0)
    graph.wait_for(lambda: "episode 0 started" in graph.log("instrument"), 60,
                   "the episode's start")
    client = graph.node.create_client(EndEpisode, topics.END_EPISODE_SERVICE)
    graph.wait_for(client.service_is_ready, 30, "the instrument's end_episode service")

    def call(index):
        future = client.call_async(EndEpisode.Request(episode_index=index))
        graph.wait_for(future.done, 30, f"the answer to ending episode {index}")
        return future.result()

    stale = call(1)
    assert not stale.success and stale.message == "episode 1 is not running (episode 0 is)"
    time.sleep(0.3)
    assert "episode 0 ended" not in graph.log("instrument")
    ended = call(0)
    assert ended.success and ended.message.startswith("ended episode 0 at scan ")
    graph.wait_for(lambda: "episode 0 ended" in graph.log("instrument"), 30, "the end")


#: a process with one node, spun by an executor or by rclpy's global one, destroyed with
#: params.destroy_nodes; the bound is replaced by a probe that lists the DDS threads on
#: entering and on leaving it
PARTICIPANT_PROBE = """
import contextlib, os, sys
import rclpy
from rclpy.node import Node
from dh_tracker_common import params, teardown

def dds_threads():
    return sorted(n for n in (open(f"/proc/self/task/{t}/comm").read().strip()
                              for t in os.listdir("/proc/self/task")) if n.startswith("dds."))
seen = {}
@contextlib.contextmanager
def probe(timeout_s, line):
    seen["entering"] = dds_threads()
    yield
    seen["leaving"] = dds_threads()
teardown.exit_if_stuck = probe
rclpy.init()
node = Node("probe")
node.create_timer(0.01, lambda: None)
if sys.argv[1] == "executor":
    executor = params.make_executor()
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.1)
    params.destroy_nodes([node], "probe", executor)
else:
    rclpy.spin_once(node, timeout_sec=0.1)
    params.destroy_nodes([node], "probe")
print(repr(seen))
"""


#: Fast DDS threads that belong to the process, not to a participant
PROCESS_THREADS = {"dds.shm.wdog", "dds.log"}


@pytest.mark.parametrize("spun_by", ["executor", "global"])
def test_the_dds_participant_is_destroyed_inside_the_teardown_bound(graph, spun_by):
    """The EventsExecutor holds its nodes' entities in use until it is shut down; the
    participant used to come down only when the executor was garbage-collected, after the
    bound had been left (a process hung there for good: teardown.py)."""
    done = subprocess.run([sys.executable, "-c", PARTICIPANT_PROBE, spun_by], env=graph.env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    seen = ast.literal_eval(done.stdout.strip().splitlines()[-1])
    # the event thread is the participant's; the shared-memory watchdog and the log thread
    # (started by Fast DDS's first log entry, e.g. a shared-memory port found unhealthy
    # under load) are the process's
    assert "dds.ev.0" in seen["entering"]
    assert set(seen["leaving"]) <= PROCESS_THREADS, seen["leaving"]
    assert "dds.shm.wdog" in seen["leaving"]

"""How the graph ends: the instrument's process (whose exit ends `ros2 launch` and the
`graph` command) exits only once the supervisor has published the last episode's result,
even when the supervisor has fallen behind the loop."""

from __future__ import annotations

import signal
import time

from dh_tracker_common import topics
from dh_tracker_msgs.msg import EpisodeResult
from dh_tracker_sim.instrument_node import ACK_TIMEOUT_S


def test_the_instrument_exits_only_after_the_supervisor_reported(graph):
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    for name in ("stage", "tracker", "supervisor"):
        graph.start(name)
    instrument = graph.start("instrument", seed=3, episode_duration_s=0.5)
    supervisor = graph.procs["supervisor"]
    graph.wait_for(lambda: "episode 0 started" in graph.log("instrument"), 60,
                   "the episode's start")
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

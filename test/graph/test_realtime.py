"""Real time on real DDS: the mechanisms (stage acting on arrival, an episode that waits for
a closed loop) and one smoke test. No timing thresholds: the numbers belong to
bench/bench_graph.py."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
from conftest import INSTALL
from geometry_msgs.msg import PointStamped

from dh_tracker_common import topics
from dh_tracker_common.conversions import point_to_nm
from dh_tracker_msgs.msg import EpisodeResult, PhotonScan

GRAPH_CMD = INSTALL / "dh_tracker_bringup/lib/dh_tracker_bringup/graph"


def test_stage_applies_each_command_on_arrival(graph):
    """A real-time ideal stage answers each command at once, with the command's stamp and
    position, and publishes nothing on its own between commands."""
    graph.listen(PointStamped, topics.STAGE_STATE, topics.STATE_PUBLISHER_QOS)
    graph.start("stage", clock_mode="realtime", command_queue_depth=1)
    pub = graph.node.create_publisher(PointStamped, topics.STAGE_COMMAND, topics.LOOP_QOS)
    graph.wait_for(lambda: pub.get_subscription_count() and graph.received(topics.STAGE_STATE),
                   30, "the stage")
    for i in range(1, 6):
        cmd = PointStamped()
        cmd.header.stamp.sec = i
        cmd.point.x, cmd.point.y, cmd.point.z = i * 1e-8, -i * 1e-8, 2e-9
        pub.publish(cmd)
        graph.wait_for(lambda i=i: any(m.header.stamp.sec == i
                                       for m in graph.received(topics.STAGE_STATE)),
                       10, f"the state answering command {i}")
        state = [m for m in graph.received(topics.STAGE_STATE) if m.header.stamp.sec == i]
        assert len(state) == 1
        np.testing.assert_allclose(point_to_nm(state[0].point), [i * 10.0, -i * 10.0, 2.0])
    count = len(graph.received(topics.STAGE_STATE))
    time.sleep(0.3)                                 # 600 periods of its 2 kHz rate
    assert len(graph.received(topics.STAGE_STATE)) == count   # 1 latched + 5 answers


def test_realtime_episode_waits_for_a_closed_loop(graph):
    """Without a tracker no stage state answers the lock-on scan: the instrument re-sends
    scan 0 and the particle does not move. Once a tracker runs, the loop closes, scan 0 is
    measured lock_on_scans times, and the episode runs, scan 1 measured at the position
    commanded from the last lock-on scan."""
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(PointStamped, topics.STAGE_STATE, topics.STATE_PUBLISHER_QOS)
    graph.start("stage", clock_mode="realtime", command_queue_depth=1)
    graph.start("instrument", clock_mode="realtime", min_scan_subscribers=1,
                episode_duration_s=1.0, lock_timeout_s=0.05, lock_on_scans=5)
    graph.wait_for(lambda: len(graph.received(topics.PHOTON_SCAN)) >= 3, 30,
                   "re-sent lock-on scans")
    scans = graph.received(topics.PHOTON_SCAN)
    assert {m.scan_index for m in scans} == {0}
    stamps = [(m.episode_index, m.header.stamp.sec, m.header.stamp.nanosec) for m in scans]
    assert len(set(stamps)) == 1, stamps
    graph.start("tracker", scan_queue_depth=1)
    graph.wait_for(lambda: any(m.scan_index > 10 for m in graph.received(topics.PHOTON_SCAN)),
                   30, "the episode's scans")
    # the stage's answer to the lock-on scan (its state history is transient local)
    stamp0 = (scans[0].header.stamp.sec, scans[0].header.stamp.nanosec)
    graph.wait_for(lambda: any((m.header.stamp.sec, m.header.stamp.nanosec) == stamp0
                               for m in graph.received(topics.STAGE_STATE)), 10,
                   "the state answering the lock-on scan")
    answer = [m for m in graph.received(topics.STAGE_STATE)
              if (m.header.stamp.sec, m.header.stamp.nanosec) == stamp0][-1]
    scan1 = next(m for m in graph.received(topics.PHOTON_SCAN) if m.scan_index == 1)
    np.testing.assert_allclose(point_to_nm(scan1.centre), point_to_nm(answer.point),
                               atol=1e-6)


@pytest.mark.parametrize("layout", ["separate"])
def test_realtime_smoke_slow_particle_is_held(graph, layout):
    """The plain real-time graph (one process per node, SCHED_FIFO where permitted) holds
    a slow particle (D = 0.05 um^2/s) for 3 s on a shared machine."""
    env = dict(graph.env)
    done = subprocess.run([str(GRAPH_CMD), "--clock-mode", "realtime", "--layout", layout,
                           "--duration-s", "3", "--diffusion-um2-per-s", "0.05",
                           "--timeout-s", "120"],
                          env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout + done.stderr
    lost = [line for line in done.stdout.splitlines() if "episodes lost" in line]
    assert lost and lost[0].split()[-1] == "0%", done.stdout + done.stderr[-3000:]
    # the scheduling: applied silently, or at most one warning per process
    warnings = [line for line in done.stderr.splitlines() if "real-time set-up refused" in line]
    assert len(warnings) <= 4



def test_realtime_supervisor_accounts_the_scans_from_loop_timing_alone(graph):
    """In real time (truth_from_seed) the supervisor reads no 2 kHz topic: each loop/timing
    entry carries its scan's centre and total count, exactly those of the photon_scan it
    times, and the supervisor's result is the one the scans themselves give (the truth
    regenerated from the seed, as the instrument draws it)."""
    from dh_tracker_msgs.msg import LoopTiming
    from dh_tracker_sim.core.metrics import MetricsAccumulator
    from dh_tracker_sim.core.physics import brownian_trajectory_nm

    seed, duration_s, d_um2 = 9, 0.5, 0.05
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(LoopTiming, topics.LOOP_TIMING, topics.LOOP_QOS)
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    graph.start("supervisor", truth_from_seed=True)
    graph.start("stage", clock_mode="realtime", command_queue_depth=1)
    graph.start("tracker", scan_queue_depth=1, loop_delay_scans=1)
    graph.start("instrument", clock_mode="realtime", seed=seed, episode_duration_s=duration_s,
                loop_delay_scans=1,
                diffusion_um2_per_s=d_um2, min_scan_subscribers=2, min_timing_subscribers=2,
                lock_on_scans=5)
    graph.wait_for(lambda: graph.received(topics.EPISODE_RESULT), 60, "the episode result")

    def readers(topic: str) -> set[str]:
        return {i.node_name for i in graph.node.get_subscriptions_info_by_topic("/" + topic)}

    # this test's view of the graph: discovery reaches each participant at its own time (on
    # a busy machine after the episode); once it holds the supervisor's loop/timing reader
    # it holds all of the supervisor's readers
    graph.wait_for(lambda: "tracker" in readers(topics.PHOTON_SCAN)
                   and "supervisor" in readers(topics.LOOP_TIMING), 30,
                   "the tracker's and the supervisor's readers in this test's graph view")
    assert "supervisor" not in readers(topics.PHOTON_SCAN)
    graph.wait_for(lambda: sum(len(b.deadline_missed) for b in graph.received(
        topics.LOOP_TIMING)) >= 1000 and len({m.scan_index for m in graph.received(
        topics.PHOTON_SCAN)}) >= 1000, 10, "every scan and its timing")
    scans = {m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}
    timed = {}
    for batch in graph.received(topics.LOOP_TIMING):
        assert batch.points_per_scan == len(scans[0].counts)
        for i in range(len(batch.deadline_missed)):
            timed[batch.first_scan_index + i] = (
                (batch.scan_centre_x[i], batch.scan_centre_y[i], batch.scan_centre_z[i]),
                batch.total_counts[i])
    assert sorted(timed) == list(range(1000)) and set(scans) == set(timed)
    for k, scan in scans.items():
        c = scan.centre
        assert timed[k] == ((c.x, c.y, c.z), sum(scan.counts)), k
    centres = np.array([timed[k][0] for k in range(1000)]) * 1e9
    truth = brownian_trajectory_nm(seed, 1000, d_um2, 5e-4, start_nm=centres[0])
    acc = MetricsAccumulator(1, 500.0)
    acc.add_scans(centres - truth, np.array([timed[k][1] for k in range(1000)]))
    expected = acc.result(5e-4, len(scans[0].counts), 1.0)
    result = graph.received(topics.EPISODE_RESULT)[0]
    assert not result.lost and result.scans == 1000
    assert result.error_xy * 1e9 == pytest.approx(expected.error_xy_nm[0], rel=1e-9)
    assert result.mean_counts_per_scan == pytest.approx(expected.mean_counts_per_scan[0])

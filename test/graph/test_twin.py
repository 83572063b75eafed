"""The lockstep twin: a real-time episode is the lockstep episode with the same seed and
loop delay m, scan by scan, up to its first deadline miss.

No timing thresholds: how many scans the comparison covers depends on the machine (the
first miss is read from ``loop/timing``, not assumed) and is printed, not asserted.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import yaml
from conftest import ROOT
from geometry_msgs.msg import PointStamped

from dh_tracker_common import topics
from dh_tracker_common.conversions import point_to_nm
from dh_tracker_msgs.msg import EpisodeEvent, LoopTiming, PhotonScan

SEED, DELAY, DURATION_S = 3, 1, 1.0


def _realtime_section(node: str) -> dict:
    """The shipped real-time overlay's parameters of one node (config/realtime.yaml)."""
    config = yaml.safe_load((ROOT / "config" / "realtime.yaml").read_text())
    return dict(config[node]["ros__parameters"])


def _run(graph, clock_mode: str, tracker: dict) -> tuple[dict, dict]:
    """One episode; its scans and timing entries by scan index."""
    with graph.lock:
        graph.messages.clear()
    stage = _realtime_section("stage") if clock_mode == "realtime" else {}
    # the loop's processes SCHED_FIFO in real time, as the graph command runs them (normal
    # scheduling where that is refused)
    graph.env["DH_TRACKER_REALTIME_PRIORITY"] = "80" if clock_mode == "realtime" else "0"
    graph.start("stage", **stage)
    graph.start("tracker", **tracker)
    graph.start("instrument", clock_mode=clock_mode, seed=SEED, loop_delay_scans=DELAY,
                episode_duration_s=DURATION_S, min_scan_subscribers=2, lock_on_scans=20)
    graph.wait_for(lambda: any(e.event == EpisodeEvent.EVENT_END
                               for e in graph.received(topics.EPISODE_EVENT)), 120,
                   f"the {clock_mode} episode's end")
    n = int(round(DURATION_S * 2000))
    graph.wait_for(lambda: sum(len(t.deadline_missed) for t in
                               graph.received(topics.LOOP_TIMING)) >= n, 20, "its timing")
    graph.stop()
    graph.procs.clear()
    scans = {m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}
    timing = {}
    for t in graph.received(topics.LOOP_TIMING):
        for i, (command, missed) in enumerate(zip(t.command_scan_index, t.deadline_missed,
                                                  strict=True)):
            timing[t.first_scan_index + i] = (command, missed)
    return scans, timing


@pytest.mark.parametrize("estimator", ["halves", "ml"])
def test_realtime_equals_its_lockstep_twin_up_to_the_first_deadline_miss(graph, estimator):
    """Real time (the shipped real-time tracker settings, SCHED_FIFO where permitted) against
    lockstep with the same seed and m = 1: every scan before the first deadline miss has
    the same counts at the same centre, and in both the command answering scan k - 1 - m
    positioned scan k."""
    # A reader history for the whole episode: this test's executor may fall seconds behind
    # the 2 kHz scans on a busy machine, and a keep-last-1000 reader then drops the oldest.
    deep = copy.copy(topics.LOOP_QOS)
    deep.depth = 20_000
    graph.listen(PhotonScan, topics.PHOTON_SCAN, deep)
    graph.listen(LoopTiming, topics.LOOP_TIMING, deep)
    graph.listen(EpisodeEvent, topics.EPISODE_EVENT, topics.EVENTS_QOS)
    graph.listen(PointStamped, topics.GROUND_TRUTH, topics.LOOP_QOS)  # lockstep waits for it
    tracker = _realtime_section("tracker")
    tracker["estimator"] = estimator
    live, live_timing = _run(graph, "realtime", tracker)
    twin, twin_timing = _run(graph, "lockstep", tracker)
    n = int(round(DURATION_S * 2000))
    assert sorted(twin_timing) == list(range(n))
    assert not any(missed for _, missed in twin_timing.values())
    # the first scan real time did not measure at its due command (a miss, or a scan it
    # dropped)
    first_miss = next((k for k in range(n) if k not in live_timing or live_timing[k][1]), n)
    misses = sum(missed for _, missed in live_timing.values())
    # (should this test's reader still lose a scan, it is not compared)
    compared = [k for k in range(first_miss) if k in live and k in twin]
    print(f"\n{estimator}: real time equals its twin for scans 0..{first_miss - 1} of {n} "
          f"({len(compared)} of them received here); {misses} deadline misses in the episode")
    if first_miss < n // 10:
        warnings.warn(f"the comparison covered only {first_miss} scans (a busy machine)",
                      stacklevel=1)
    assert compared and compared[0] == 0
    for k in range(first_miss):
        assert live_timing[k][0] == twin_timing[k][0] == (max(0, k - 1 - DELAY) if k else -1)
    for k in compared:
        assert list(live[k].counts) == list(twin[k].counts), f"scan {k}"
        np.testing.assert_allclose(point_to_nm(live[k].centre), point_to_nm(twin[k].centre),
                                   rtol=0, atol=1e-6, err_msg=f"scan {k}")

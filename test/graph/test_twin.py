"""The lockstep twin: a real-time episode is the lockstep episode with the same seed and
loop delay m, scan by scan, its deadline misses replayed (``hold_scans``), for as long as
the tracker answered every scan.

A real-time tracker that falls behind answers the newer of two scans only (its reader
keeps the newest); from then on its filter has seen other scans than the lockstep one.
No timing thresholds: how many scans the comparison covers depends on the machine (the
misses are read from ``loop/timing``, the answered scans from ``stage/command``, not
assumed) and is printed, not asserted.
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


def _run(graph, clock_mode: str, tracker: dict, **instrument) -> tuple[dict, dict, set]:
    """One episode; its scans and timing entries by scan index, and the scans the tracker
    answered (a stage/command stamped with the scan's stamp)."""
    with graph.lock:
        graph.messages.clear()
    stage = _realtime_section("stage") if clock_mode == "realtime" else {}
    # the loop's processes SCHED_FIFO in real time, as the graph command runs them (normal
    # scheduling where that is refused)
    graph.env["DH_TRACKER_REALTIME_PRIORITY"] = "80" if clock_mode == "realtime" else "0"
    graph.start("stage", **stage)
    graph.start("tracker", **tracker)
    graph.start("instrument", clock_mode=clock_mode, seed=SEED, loop_delay_scans=DELAY,
                episode_duration_s=DURATION_S, min_scan_subscribers=2, lock_on_scans=20,
                **instrument)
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
    index = {(m.header.stamp.sec, m.header.stamp.nanosec): k for k, m in scans.items()}
    answered = {index.get((c.header.stamp.sec, c.header.stamp.nanosec))
                for c in graph.received(topics.STAGE_COMMAND)} - {None}
    return scans, timing, answered


@pytest.mark.parametrize("estimator", ["halves", "ml"])
def test_realtime_equals_its_lockstep_twin_with_its_misses_replayed(graph, estimator):
    """Real time (the shipped real-time tracker settings, SCHED_FIFO where permitted) against
    lockstep with the same seed, m = 1 and real time's missed scans as ``hold_scans``:
    while the tracker answered every scan, each scan has the same counts at the same
    centre, the same command positioned it and the same scans missed their deadline;
    before the first miss that command is the one answering scan k - 1 - m."""
    # A reader history for the whole episode: this test's executor may fall seconds behind
    # the 2 kHz scans on a busy machine, and a keep-last-1000 reader then drops the oldest.
    deep = copy.copy(topics.LOOP_QOS)
    deep.depth = 20_000
    graph.listen(PhotonScan, topics.PHOTON_SCAN, deep)
    graph.listen(LoopTiming, topics.LOOP_TIMING, deep)
    graph.listen(EpisodeEvent, topics.EPISODE_EVENT, topics.EVENTS_QOS)
    graph.listen(PointStamped, topics.GROUND_TRUTH, topics.LOOP_QOS)  # lockstep waits for it
    graph.listen(PointStamped, topics.STAGE_COMMAND, deep)
    tracker = _realtime_section("tracker")
    tracker["estimator"] = estimator
    live, live_timing, answered = _run(graph, "realtime", tracker)
    n = int(round(DURATION_S * 2000))
    # The comparison's end: the first scan real time did not time (one it dropped), or the
    # first scan after the tracker left one unanswered plus the m + 1 scans its earlier
    # commands still position.
    dropped = next((k for k in range(n) if k not in live_timing), n)
    unanswered = next((k for k in range(n) if k not in answered), n)
    end = min(dropped, unanswered + 2 + DELAY, n)
    holds = [k for k in range(end) if live_timing[k][1]]
    twin, twin_timing, _ = _run(graph, "lockstep", tracker,
                                **({"hold_scans": holds} if holds else {}))
    assert sorted(twin_timing) == list(range(n))
    assert [k for k in range(n) if twin_timing[k][1]] == holds
    misses = sum(missed for _, missed in live_timing.values())
    # (should this test's reader still lose a scan, it is not compared)
    compared = [k for k in range(end) if k in live and k in twin]
    print(f"\n{estimator}: real time equals its twin for scans 0..{end - 1} of {n} "
          f"({len(compared)} of them received here, {len(holds)} deadline misses among "
          f"them replayed); {misses} misses in the episode, the first scan left unanswered "
          f"{unanswered if unanswered < n else 'none'}")
    if end < n // 10:
        warnings.warn(f"the comparison covered only {end} scans (a busy machine)",
                      stacklevel=1)
    assert compared and compared[0] == 0
    first_miss = holds[0] if holds else end
    for k in range(first_miss):
        assert live_timing[k][0] == (max(0, k - 1 - DELAY) if k else -1), f"scan {k}"
    for k in range(end):
        assert live_timing[k] == twin_timing[k], f"scan {k}"
    for k in compared:
        assert list(live[k].counts) == list(twin[k].counts), f"scan {k}"
        np.testing.assert_allclose(point_to_nm(live[k].centre), point_to_nm(twin[k].centre),
                                   rtol=0, atol=1e-6, err_msg=f"scan {k}")

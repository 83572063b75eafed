"""Hardware-contract conformance: what any instrument or stage driver must do.

Written once, run against every implementation (python-microscope's device contract tests
are the model). The simulated nodes are the implementations here; a real photon-counter or
galvo/piezo driver is checked by adding its node to ``INSTRUMENTS`` / ``STAGES`` (a name
the ``graph`` fixture can start, with params overrides). The contract itself is written up
in docs/hardware_contract.md.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from geometry_msgs.msg import Point, PointStamped

from dh_tracker_common import topics
from dh_tracker_common.conversions import point_to_nm, stamp_to_ns
from dh_tracker_msgs.msg import LoopTiming, PhotonScan

_SIM = {"min_scan_subscribers": 1, "episode_duration_s": 0.2}
INSTRUMENTS = {
    "sim-lockstep": ("instrument", {"clock_mode": "lockstep", **_SIM}),
    "sim-lockstep-m2": ("instrument", {"clock_mode": "lockstep", "loop_delay_scans": 2, **_SIM}),
    # lockstep replaying a real-time episode's deadline misses (the stage held at these scans)
    "sim-lockstep-m2-held": ("instrument", {"clock_mode": "lockstep", "loop_delay_scans": 2,
                                            "hold_scans": [5, 6, 50, 199], **_SIM}),
    # (this test answers from a Python executor: a delay of 10 scans lets most answers come
    # in time; the graph's own loop runs with 1)
    "sim-realtime-m10": ("instrument", {"clock_mode": "realtime", "loop_delay_scans": 10,
                                       "lock_on_scans": 5, **_SIM}),
}
STAGES = {"sim-lockstep": ("stage", {"clock_mode": "lockstep"}),
          "sim-realtime": ("stage", {"clock_mode": "realtime"})}


def _cases(impls: dict) -> list:
    """The implementations as pytest params; a real-time one is marked ``realtime`` (it runs
    in the serial real-time part of ``make test``: on a loaded machine it drops scans)."""
    return [pytest.param(k, marks=pytest.mark.realtime) if v[1]["clock_mode"] == "realtime"
            else k for k, v in sorted(impls.items())]


@pytest.mark.parametrize("impl", _cases(INSTRUMENTS))
def test_instrument_contract(graph, impl):
    """Scans are well formed, numbered, time-ordered, and follow the timing model: scan j
    is centred on the state answering scan max(0, j - 1 - m) when that came in time, else
    (a deadline miss, real time only) on the previous scan's centre; loop/timing says
    which, for every scan."""
    name, params = INSTRUMENTS[impl]
    delay = params.get("loop_delay_scans", 0)
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(LoopTiming, topics.LOOP_TIMING, topics.LOOP_QOS)
    graph.listen(PointStamped, topics.GROUND_TRUTH, topics.LOOP_QOS)   # sim-only topic
    state_pub = graph.node.create_publisher(PointStamped, topics.STAGE_STATE,
                                            topics.STATE_PUBLISHER_QOS)
    positions = {}

    def answer(scan: PhotonScan) -> None:
        # Act as tracker + stage: move the stage to a known, scan-dependent position.
        k = scan.scan_index
        positions[k] = (1e-9 * k, -2e-9 * k, 0.5e-9 * k)
        state = PointStamped(point=Point(x=positions[k][0], y=positions[k][1],
                                         z=positions[k][2]))
        state.header = scan.header
        state_pub.publish(state)

    graph.node.create_subscription(PhotonScan, topics.PHOTON_SCAN, answer, topics.LOOP_QOS)
    graph.start(name, **params)
    # 200 distinct scans: a real-time instrument repeats the lock-on scan 0, so counting
    # messages went on with 199 distinct ones when the timing batch outran the last scan
    graph.wait_for(lambda: len({m.scan_index for m in graph.received(topics.PHOTON_SCAN)})
                   >= 200, 30, "200 scans")
    graph.wait_for(lambda: sum(len(t.deadline_missed) for t in
                               graph.received(topics.LOOP_TIMING)) >= 200, 30, "loop timing")
    # (a real-time instrument repeats the lock-on scan 0, identical, until it is answered)
    scans = list({m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}.values())
    scans = sorted(scans, key=lambda m: m.scan_index)[:200]
    assert [m.scan_index for m in scans] == list(range(200))
    stamps = [stamp_to_ns(m.header.stamp) for m in scans]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    for m in scans:
        assert m.header.frame_id
        assert len(m.angles) == len(m.counts) >= 3
        assert math.isfinite(m.radius) and m.radius > 0
        assert m.dwell_time > 0
        assert np.all(np.diff(np.asarray(m.angles)) > 0)
    timing = {}
    for t in graph.received(topics.LOOP_TIMING):
        assert t.loop_delay_scans == delay
        for i, (command, missed, slack) in enumerate(zip(t.command_scan_index,
                                                         t.deadline_missed, t.slack,
                                                         strict=True)):
            timing[t.first_scan_index + i] = (command, missed, slack)
    assert timing[0][:2] == (-1, False)
    np.testing.assert_allclose(point_to_nm(scans[0].centre), 0.0, atol=1e-6)
    misses = 0
    for prev, scan in itertools.pairwise(scans):
        j = scan.scan_index
        command, missed, slack = timing[j]
        if missed:
            misses += 1
            np.testing.assert_allclose(point_to_nm(scan.centre), point_to_nm(prev.centre),
                                       atol=1e-6)
            assert not slack >= 0.0           # NaN (not come yet) or negative: late
        else:
            assert command == max(0, j - 1 - delay)
            np.testing.assert_allclose(point_to_nm(scan.centre),
                                       np.array(positions[command]) * 1e9, atol=1e-6)
            assert params["clock_mode"] == "lockstep" or slack >= 0.0
    if params["clock_mode"] == "lockstep":        # misses only where they are replayed
        held = set(params.get("hold_scans", ()))
        assert {j for j in range(1, len(scans)) if timing[j][1]} == held
        assert misses == len(held)
    print(f"{impl}: {misses} deadline misses in {len(scans) - 1} scans")


@pytest.mark.parametrize("impl", sorted(STAGES))
def test_stage_contract(graph, impl):
    """Each command is realised and answered with the command's stamp; travel limits hold;
    without commands the stage holds its position."""
    name, params = STAGES[impl]
    states = []
    graph.node.create_subscription(PointStamped, topics.STAGE_STATE, states.append,
                                   topics.STATE_QOS)
    cmd_pub = graph.node.create_publisher(PointStamped, topics.STAGE_COMMAND, topics.LOOP_QOS)
    graph.start(name, travel_xy_nm=5000.0, **params)
    graph.wait_for(lambda: cmd_pub.get_subscription_count() > 0 and states, 20, "the stage")
    targets = [(1e-7, 2e-7, -3e-7), (2e-5, 0.0, 0.0), (-4e-7, 1e-7, 1e-7)]
    for i, (x, y, z) in enumerate(targets):
        cmd = PointStamped(point=Point(x=x, y=y, z=z))
        cmd.header.stamp.sec, cmd.header.frame_id = 100 + i, "stage"
        cmd_pub.publish(cmd)
        graph.wait_for(lambda i=i: any(s.header.stamp.sec == 100 + i for s in states), 10,
                       f"the state answering command {i}")
    answered = {s.header.stamp.sec: point_to_nm(s.point) for s in states}
    np.testing.assert_allclose(answered[100], np.array(targets[0]) * 1e9, atol=1e-6)
    assert answered[101][0] == pytest.approx(5000.0)      # clipped to the travel
    last = point_to_nm(states[-1].point)
    n = len(states)
    graph.wait_for(lambda: True, 0.3, "")
    for s in states[n:]:
        np.testing.assert_allclose(point_to_nm(s.point), last, atol=1e-6)

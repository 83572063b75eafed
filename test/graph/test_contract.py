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
from dh_tracker_msgs.msg import PhotonScan

INSTRUMENTS = {"sim-lockstep": ("instrument", {"clock_mode": "lockstep", "min_scan_subscribers": 1,
                                               "episode_duration_s": 0.2})}
STAGES = {"sim-lockstep": ("stage", {"clock_mode": "lockstep"}),
          "sim-realtime": ("stage", {"clock_mode": "realtime"})}


@pytest.mark.parametrize("impl", sorted(INSTRUMENTS))
def test_instrument_contract(graph, impl):
    """Scans are well formed, numbered, time-ordered, and centred on the stage state."""
    name, params = INSTRUMENTS[impl]
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(PointStamped, topics.GROUND_TRUTH, topics.LOOP_QOS)   # sim-only topic
    state_pub = graph.node.create_publisher(PointStamped, topics.STAGE_STATE, topics.STATE_QOS)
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
    graph.wait_for(lambda: len(graph.received(topics.PHOTON_SCAN)) >= 200, 30, "200 scans")
    scans = sorted(graph.received(topics.PHOTON_SCAN), key=lambda m: m.scan_index)[:200]
    assert [m.scan_index for m in scans] == list(range(200))
    stamps = [stamp_to_ns(m.header.stamp) for m in scans]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    for m in scans:
        assert m.header.frame_id
        assert len(m.angles) == len(m.counts) >= 3
        assert math.isfinite(m.radius) and m.radius > 0
        assert m.dwell_time > 0
        assert np.all(np.diff(np.asarray(m.angles)) > 0)
    for m in scans[1:]:
        np.testing.assert_allclose(point_to_nm(m.centre),
                                   np.array(positions[m.scan_index - 1]) * 1e9, atol=1e-6)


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

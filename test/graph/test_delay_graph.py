"""The loop delay through the nodes, in lockstep: ``loop_delay_scans = m`` in the instrument
and the tracker gives the reference runner's episode with ``delay_scans = m``."""

from __future__ import annotations

import numpy as np
import pytest

from dh_tracker_common import topics
from dh_tracker_common.conversions import point_to_nm
from dh_tracker_control.core import ControllerConfig
from dh_tracker_msgs.msg import EpisodeResult, PhotonScan
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch

DELAY_CASES = {
    # m = 2 with the paper's estimator and its delay-compensated command (a = K J)
    "halves_m2": (2, {"delay_compensation": True},
                  dict(compensation_loop_gains=(0.24, 0.24, 0.07))),
    # m = 1 with the ML filter and its drift term: its command predicts m + 1 scans ahead
    "ml_m1": (1, {"estimator": "ml", "ml_velocity_gain": 0.05},
              dict(controller=ControllerConfig(estimator="ml", ml_velocity_gain=0.05))),
}


@pytest.mark.parametrize("case", sorted(DELAY_CASES))
def test_lockstep_loop_delay_through_the_nodes_equals_the_reference_runner(graph, case):
    """loop_delay_scans = m in the lockstep instrument (and the tracker) gives the
    reference runner's episode with delay_scans = m and the same law, count for count, and
    the fused kernel's tracking time and errors."""
    m, tracker, ref_args = DELAY_CASES[case]
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    graph.start_container(("stage", "tracker", "supervisor", "instrument"),
                          tracker=dict(loop_delay_scans=m, **tracker),
                          instrument=dict(seed=5, episode_duration_s=0.5,
                                          min_scan_subscribers=3, loop_delay_scans=m))
    graph.wait_for(lambda: graph.received(topics.EPISODE_RESULT), 60, "the episode result")
    graph.wait_for(lambda: len({m.scan_index for m in graph.received(topics.PHOTON_SCAN)})
                   >= 900, 20, "the photon scans")
    by_index = {m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}
    index = np.array(sorted(by_index))
    counts = np.array([list(by_index[k].counts) for k in index])
    centres = np.array([point_to_nm(by_index[k].centre) for k in index])
    result = graph.received(topics.EPISODE_RESULT)[0]
    assert result.loop_delay_scans == m and result.deadline_misses == 0
    config_args = {k: v for k, v in ref_args.items() if k == "controller"}
    config = EpisodeConfig(duration_s=0.5, delay_scans=m, **config_args)
    ref = run_episodes(config, [5], record=True,
                       compensation_loop_gains=ref_args.get("compensation_loop_gains"))
    np.testing.assert_array_equal(counts, ref.trace.counts[0][index])
    np.testing.assert_allclose(centres, ref.trace.stage_nm[0][index], rtol=0, atol=1e-6)
    assert result.error_xy * 1e9 == pytest.approx(ref.metrics.error_xy_nm[0], rel=1e-9)
    assert result.tracking_time == pytest.approx(ref.metrics.tracking_time_s[0])
    if "compensation_loop_gains" not in ref_args:
        fused = evaluate_batch(config_to_theta(config), config, [5], backend="fused",
                               threads=1).metrics
        np.testing.assert_array_equal(fused.tracked_scans, ref.metrics.tracked_scans)
        np.testing.assert_allclose(fused.error_xy_nm, ref.metrics.error_xy_nm, rtol=1e-9)

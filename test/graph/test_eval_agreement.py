"""The node graph in lockstep gives the batch evaluator's T per seed.

For D in {1, 5, 10} and both estimator-controllers, 10 seeds run as 10 episodes of one
lockstep graph (all four nodes in one container, the ``single`` layout, the fastest), with
the tuned Theta of docs/REPRODUCTION.md (the ``medium`` budget), and each episode's
tracking time (EpisodeResult) is compared with ``evaluate_batch`` on the same seeds.

Expected: equal for every seed. Counts are drawn from the same counter-based streams; the
positions cross the wire in metres (nm -> m -> nm, ~1e-7 nm), and the ML filter's
one-scan path (numba, tracker node) and the fused kernel sum in the same order but form a
few products differently (~1 ulp). A count can change only if its uniform lies within that
relative error (~1e-15) of a CDF step: ~1e-15 x 30 points x 1000 scans per episode.
The episodes are short (0.5 s: still lost and full episodes among the seeds, checked
below) and the six graphs run at the same time, while the test process runs the evaluator,
so the test fits a CI run; the graph's episodes start wherever the stage is
(translation-invariant dynamics), the evaluator's at the origin. A lost episode is ended
early (the supervisor's ``end_episode_on_loss``), so the episode boundaries also exercise a
stage answer still in flight when the next episode starts.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_graph

from dh_tracker_common import topics
from dh_tracker_control.core.tracker import ControllerConfig
from dh_tracker_msgs.msg import EpisodeResult
from dh_tracker_sim.core import MotionConfig
from dh_tracker_tuning.core import EpisodeConfig
from dh_tracker_tuning.core.evaluator import evaluate_batch, theta_to_config

SEEDS = 10
DURATION_S = 0.5
#: the second ten of the pipeline's evaluation seeds (2,000,000 on): among them the ML
#: filter loses one episode (at D = 10) and the paper's estimator every one at D = 10 and
#: none at D = 1 and 5, so that both kinds of episode end are compared (checked below)
FIRST_SEED = 2_000_010
#: Theta = [G, R, n, r_scan, k3] per (estimator, D) (docs/REPRODUCTION.md, medium budget)
THETA = {
    ("halves", 1.0): [14.558876, 1197.964978, 16.0, 952.128078, 93.081648],
    ("halves", 5.0): [62.350752, 1199.642129, 20.0, 922.391714, 216.400638],
    ("halves", 10.0): [44.690214, 946.825714, 17.0, 750.162851, 220.0],
    ("ml", 1.0): [15.703402, 966.238913, 15.0, 1198.830159, 62.190681],
    ("ml", 5.0): [104.893616, 1124.478352, 15.0, 807.183913, 62.191002],
    ("ml", 10.0): [40.853221, 1197.740087, 20.0, 1054.138282, 62.190553],
}


def _params(estimator: str, d: float, theta) -> dict[str, dict]:
    base = EpisodeConfig(motion=MotionConfig(d), duration_s=DURATION_S,
                         controller=ControllerConfig(estimator=estimator))
    c = theta_to_config(np.asarray(theta, dtype=float), base)
    instrument = dict(seed=FIRST_SEED, episodes=SEEDS, episode_duration_s=DURATION_S,
                      diffusion_um2_per_s=d, peak_counts=c.psf.peak_counts,
                      lobe_radius_nm=c.psf.lobe_radius_nm, n_points=c.scan.n_points,
                      scan_radius_nm=c.scan.scan_radius_nm, min_scan_subscribers=2)
    tracker = dict(k3_nm_per_rad=c.controller.k3_nm_per_rad, estimator=estimator,
                   ml_peak_counts=c.psf.peak_counts, ml_lobe_radius_nm=c.psf.lobe_radius_nm,
                   ml_diffusion_um2_per_s=d)
    # The supervisor's default ends an episode once it is lost, while the stage's answer to
    # the last scan is still in flight: the next episode must not take it for its own.
    supervisor = dict(end_episode_on_loss=True)
    return {"instrument": instrument, "tracker": tracker, "supervisor": supervisor}, base


#: (estimator, D) of every case
CASES = [(estimator, d) for d in (1.0, 5.0, 10.0) for estimator in ("halves", "ml")]


def _start(graph, estimator: str, d: float) -> None:
    params, _ = _params(estimator, d, THETA[(estimator, d)])
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    graph.start_container(("instrument", "stage", "tracker", "supervisor"), **params)


def _evaluator_tracking_times(estimator: str, d: float) -> np.ndarray:
    """The batch evaluator's tracking time of every seed of a case."""
    theta = THETA[(estimator, d)]
    _, base = _params(estimator, d, theta)
    seeds = np.arange(FIRST_SEED, FIRST_SEED + SEEDS, dtype=np.uint64)
    return evaluate_batch(np.asarray(theta, dtype=float), base, seeds).metrics.tracking_time_s


@pytest.fixture(scope="module")
def episode_results(tmp_path_factory):
    """The graphs of every case at the same time, each in a domain and a process of its own
    (a lockstep graph waits on its own messages, not on the clock, so they do not disturb
    one another): ((estimator, D) -> its EpisodeResults, sorted by seed; (estimator, D) ->
    the evaluator's tracking times, computed while the graphs run)."""
    graphs = {}
    try:
        for estimator, d in CASES:
            graphs[(estimator, d)] = make_graph(
                tmp_path_factory.mktemp(f"agreement_{estimator}_d{d:g}"))
            _start(graphs[(estimator, d)], estimator, d)
        expected = {case: _evaluator_tracking_times(*case) for case in CASES}
        results = {}
        for case, graph in graphs.items():
            graph.wait_for(lambda graph=graph: len(graph.received(topics.EPISODE_RESULT))
                           >= SEEDS, 600, f"{SEEDS} episode results of {case}")
            results[case] = sorted(graph.received(topics.EPISODE_RESULT), key=lambda m: m.seed)
    finally:
        for graph in graphs.values():
            graph.close()
    return results, expected


# the tests whose fixtures run several graphs at once (these, and test_graph.py's) share one
# group: one worker runs them one after another (side by side, two such fixtures slowed
# lockstep to 0.07x real time)
@pytest.mark.xdist_group("several_graphs")
@pytest.mark.parametrize("estimator", ["halves", "ml"])
@pytest.mark.parametrize("d", [1.0, 5.0, 10.0])
def test_graph_tracking_times_equal_the_batch_evaluator(episode_results, estimator, d):
    results = episode_results[0][(estimator, d)]
    got = np.array([m.tracking_time for m in results[:SEEDS]])
    seeds = np.array([m.seed for m in results[:SEEDS]], dtype=np.uint64)
    assert seeds.tolist() == list(range(FIRST_SEED, FIRST_SEED + SEEDS))
    want = episode_results[1][(estimator, d)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


@pytest.mark.xdist_group("several_graphs")
def test_the_cases_hold_lost_and_full_episodes(episode_results):
    """The comparison above covers episodes ended by a loss (a stage answer in flight at the
    boundary) and episodes tracked to the end, with either estimator."""
    for estimator in ("halves", "ml"):
        times = np.concatenate([episode_results[1][(estimator, d)] for d in (1.0, 5.0, 10.0)])
        assert (times < DURATION_S - 1e-9).any() and (times > DURATION_S - 1e-9).any()

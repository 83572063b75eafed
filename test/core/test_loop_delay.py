"""The loop's delay m in every model: the reference runner, the fused kernel and the ML
filter's prediction (the graph's nodes against the reference runner: test/graph/test_realtime.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dh_tracker_common.core.validation import ConfigError
from dh_tracker_control.core import ControllerConfig
from dh_tracker_control.core.ml_tracker import MlSettings, MlTracker, PsfModel, SingleScanMl
from dh_tracker_control.core.tracker import loop_gains_of
from dh_tracker_sim.core import MotionConfig
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch

SEEDS = np.arange(8)


def _config(estimator: str, d: float, m: int, **kw) -> EpisodeConfig:
    ctrl = ControllerConfig(estimator=estimator,
                            ml_velocity_gain=0.02 if estimator == "ml" else 0.0)
    return EpisodeConfig(duration_s=0.5, motion=MotionConfig(d), controller=ctrl,
                         delay_scans=m, **kw)


def test_the_config_delay_is_the_runner_argument():
    """EpisodeConfig.delay_scans and run_episodes(delay_scans=) are the same loop."""
    a = run_episodes(_config("halves", 1.0, 2), SEEDS, record=True)
    b = run_episodes(_config("halves", 1.0, 0), SEEDS, record=True, delay_scans=2)
    np.testing.assert_array_equal(a.trace.counts, b.trace.counts)
    # scan j at the stage commanded from scan max(0, j - 3): each of scans 1..3 at command 0
    stage = a.trace.stage_nm[0]
    np.testing.assert_array_equal(stage[1], stage[3])
    with pytest.raises(ConfigError, match="delay_scans"):
        EpisodeConfig(delay_scans=-1)


def test_delay_compensation_uses_the_loop_gain_of_the_gains():
    base = _config("halves", 1.0, 1, delay_compensation=True)
    a = run_episodes(base, SEEDS).metrics
    b = run_episodes(dataclasses.replace(base, delay_compensation=False), SEEDS,
                     compensation_loop_gains=loop_gains_of(base.controller.gains)).metrics
    np.testing.assert_array_equal(a.tracked_scans, b.tracked_scans)
    np.testing.assert_array_equal(a.error_xyz_nm, b.error_xyz_nm)


@pytest.mark.parametrize("case", ["halves", "halves_compensated",
                                  pytest.param("ml", marks=pytest.mark.slow)])
@pytest.mark.parametrize("m", [0, 1, 3])
def test_fused_kernel_equals_the_reference_runner_with_a_delay(case, m):
    """Count for count: the fused kernel's rows with the loop delay m equal run_episodes.
    D so that the episodes are lost at different scans (a different loss scan would show)."""
    estimator = "ml" if case == "ml" else "halves"
    base = _config(estimator, 5.0 if estimator == "ml" else 2.0, m,
                   delay_compensation=case == "halves_compensated")
    fused = evaluate_batch(config_to_theta(base), base, SEEDS, backend="fused",
                           threads=1).metrics
    ref = run_episodes(base, SEEDS).metrics
    np.testing.assert_array_equal(fused.tracked_scans, ref.tracked_scans)
    np.testing.assert_array_equal(fused.lost, ref.lost)
    np.testing.assert_allclose(fused.mean_counts_per_scan, ref.mean_counts_per_scan,
                               rtol=1e-12)
    np.testing.assert_allclose(fused.error_xyz_nm, ref.error_xyz_nm,
                               rtol=1e-9 if estimator == "ml" else 0)
    # the numpy evaluator (the reference runner for a delay) agrees too
    numpy = evaluate_batch(config_to_theta(base), base, SEEDS, backend="numpy").metrics
    np.testing.assert_array_equal(numpy.tracked_scans, ref.tracked_scans)


def test_a_delay_changes_the_episode():
    for estimator in ("halves", "ml"):
        a = run_episodes(_config(estimator, 5.0, 0), SEEDS).metrics
        b = run_episodes(_config(estimator, 5.0, 1), SEEDS).metrics
        assert not np.array_equal(a.error_xyz_nm, b.error_xyz_nm)


def test_the_ml_command_predicts_m_plus_1_scans_ahead():
    """x_hat + (m + 1) v: the same filter state, the command moved by m times the drift;
    the node's one-scan filter computes the same command."""
    rng = np.random.default_rng(5)
    model = PsfModel()
    angles = np.linspace(0.0, 2 * np.pi, 15, endpoint=False)
    off_x, off_y = 1200.0 * np.cos(angles), 1200.0 * np.sin(angles)
    counts = rng.poisson(3.0, size=(6, 15))
    commands = {}
    for m in (0, 2):
        settings = MlSettings(velocity_gain=0.3, delay_scans=m)
        batch = MlTracker(1, model, settings)
        single = SingleScanMl(model, settings, compiled=False)
        centre = np.zeros(3)
        for c in counts:
            command = batch.command_nm(centre[None], c[None], off_x, off_y)[0]
            one, _ = single.command_nm(centre.tolist(), c.tolist(), angles, 1200.0)
            np.testing.assert_allclose(one, command, rtol=0, atol=1e-9)
            centre = command
        commands[m] = (command, batch.x_hat[0].copy(), batch.velocity[0].copy())
    # with m = 2 the filter saw other centres; check the law on its own state
    command, x_hat, v = commands[2]
    np.testing.assert_allclose(command, x_hat + 3.0 * v, rtol=0, atol=1e-9)
    assert np.abs(v).max() > 0

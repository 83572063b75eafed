"""The ML estimator-controller (core/ml_tracker.py) and its fused-kernel twin."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dh_tracker_common.core.validation import ConfigError
from dh_tracker_control.core.ml_tracker import (
    PsfModel,
    crb_nm,
    expected_and_gradient,
    fisher_information,
    map_offset,
)
from dh_tracker_control.core.tracker import ControllerConfig
from dh_tracker_sim.core import MotionConfig
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.episode import MlModelScale
from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch

N = 15
ANG = 2 * np.pi * np.arange(N) / N
OX, OY = 1200.0 * np.cos(ANG), 1200.0 * np.sin(ANG)
FLAT = np.eye(3) * 1e12      # a prior that says nothing: plain maximum likelihood


def test_gradient_matches_finite_differences():
    model = PsfModel()
    delta = np.array([[40.0, -70.0, 150.0]])
    _, grad = expected_and_gradient(delta, OX, OY, model)
    for axis in range(3):
        h = np.zeros(3)
        h[axis] = 1e-3
        up, _ = expected_and_gradient(delta + h, OX, OY, model)
        down, _ = expected_and_gradient(delta - h, OX, OY, model)
        np.testing.assert_allclose(grad[0, :, axis], (up - down)[0] / 2e-3, rtol=1e-5,
                                   atol=1e-9)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (60.0, -90.0, 120.0), (-150.0, 40.0, -200.0)])
def test_recovers_known_offset_from_noise_free_counts(offset):
    model = PsfModel()
    truth = np.array([offset])
    lam, _ = expected_and_gradient(truth, OX, OY, model)   # the counts' expectations
    delta, _ = map_offset(lam, OX, OY, model, np.zeros((1, 3)), FLAT[None], iterations=20)
    np.testing.assert_allclose(delta[0], truth[0], atol=1e-3)


def test_unbiased_within_crlb_tolerance_and_efficient():
    """Mean of M estimates within 4 CRB/sqrt(M) of the truth per axis (4 sigma of the mean of
    an efficient estimator); their spread within 15 % of the CRB (the sampling error of a
    std from M = 3000 draws is 1.3 %; 15 % leaves room for the small-count excess)."""
    model = PsfModel(peak_counts=60.0)
    truth = np.array([30.0, -20.0, 50.0])
    m = 3000
    lam, _ = expected_and_gradient(truth[None], OX, OY, model)
    counts = np.random.default_rng(1234).poisson(np.broadcast_to(lam, (m, N)))
    delta, _ = map_offset(counts, OX, OY, model, np.zeros((m, 3)), np.tile(FLAT, (m, 1, 1)),
                          iterations=8)
    crb = crb_nm(OX[None], OY[None], model, truth)
    tol = 4 * crb / np.sqrt(m)
    assert np.all(np.abs(delta.mean(axis=0) - truth) < tol), (delta.mean(axis=0), tol)
    np.testing.assert_allclose(delta.std(axis=0, ddof=1), crb, rtol=0.15)


def test_fisher_information_is_symmetric_positive_definite():
    info = fisher_information(np.zeros((1, 3)), OX, OY, PsfModel())[0]
    np.testing.assert_allclose(info, info.T, rtol=1e-12, atol=1e-12 * np.abs(info).max())
    assert np.all(np.linalg.eigvalsh(info) > 0)


def _ml(base: EpisodeConfig, **kw) -> EpisodeConfig:
    return dataclasses.replace(base, controller=dataclasses.replace(
        base.controller, estimator="ml", **kw))


def _assert_fused_equals_reference(base):
    """The fused kernel's ML rows give the numpy reference runner's episodes (6 seeds)."""
    seeds = np.arange(6)
    fused = evaluate_batch(config_to_theta(base), base, seeds, backend="fused",
                           threads=1).metrics
    ref = run_episodes(base, seeds).metrics
    np.testing.assert_array_equal(fused.tracked_scans, ref.tracked_scans)
    np.testing.assert_allclose(fused.error_xyz_nm, ref.error_xyz_nm, rtol=1e-9)
    np.testing.assert_allclose(fused.mean_counts_per_scan, ref.mean_counts_per_scan, rtol=1e-12)
    return fused


@pytest.mark.parametrize("d", [1.0, 10.0])
def test_fused_kernel_equals_numpy_reference(d):
    base = _ml(EpisodeConfig(duration_s=0.5, motion=MotionConfig(d)), ml_velocity_gain=0.01)
    _assert_fused_equals_reference(base)


def test_ml_tracks_better_than_halves_at_default_theta():
    """At D = 7 and the paper's printed Theta the paper's estimator loses the particle in
    tens of ms; the ML filter tracks for about a second or more (fixed seeds)."""
    base = EpisodeConfig(duration_s=2.0, motion=MotionConfig(7.0))
    seeds = np.arange(20)
    halves = evaluate_batch(config_to_theta(base), base, seeds, threads=1).metrics
    ml = evaluate_batch(config_to_theta(base), _ml(base), seeds, threads=1).metrics
    assert ml.tracking_time_s.mean() > 10 * halves.tracking_time_s.mean()


@pytest.mark.slow
def test_drift_term_follows_a_constant_velocity():
    """With a 20 um/s lateral drift (10 nm per scan) the integral term removes the lag:
    the mean lateral error is smaller with it than without."""
    from dh_tracker_tuning.evaluation.trajectories import drift
    base = EpisodeConfig(duration_s=1.0, motion=MotionConfig(0.5))
    seeds = np.arange(8)
    traj = drift(seeds, 2000, 0.5, base.scan.period_s, (20000.0, 0.0, 0.0))
    without = run_episodes(_ml(base), seeds, trajectories_nm=traj).metrics
    with_v = run_episodes(_ml(base, ml_velocity_gain=0.02), seeds, trajectories_nm=traj).metrics
    assert np.nanmean(with_v.mae_nm[:, 0]) < 0.8 * np.nanmean(without.mae_nm[:, 0])


def test_bad_estimator_is_refused_with_its_name():
    with pytest.raises(ConfigError, match="estimator = 'kalman' is invalid"):
        ControllerConfig(estimator="kalman")


@pytest.mark.parametrize("compiled", [True, False])
def test_single_scan_ml_equals_the_batch_filter(compiled):
    """The node's one-scan path (element by element, numba or Python) follows the batch
    numpy filter over 50 scans of a moving scan centre to 1e-9 nm."""
    from dh_tracker_control.core.ml_tracker import MlSettings, MlTracker, SingleScanMl
    model = PsfModel()
    settings = MlSettings(diffusion_um2_per_s=5.0, velocity_gain=0.01)
    rng = np.random.default_rng(5)
    batch = MlTracker(1, model, settings)
    one = SingleScanMl(model, settings, compiled=compiled)
    particle = np.cumsum(rng.normal(0, 70, (50, 3)), axis=0)
    centre = np.zeros(3)
    for k in range(50):
        lam, _ = expected_and_gradient((particle[k] - centre)[None], OX, OY, model)
        counts = rng.poisson(lam[0])
        cmd_b = batch.command_nm(centre[None], counts[None], OX[None], OY[None])[0]
        cmd_1, _ = one.command_nm(centre.tolist(), counts.tolist(), ANG.tolist(), 1200.0)
        np.testing.assert_allclose(cmd_1, cmd_b, rtol=0, atol=1e-9)
        centre = cmd_b


MISMATCH = MlModelScale(peak=0.7, lobe_radius=1.1, sigma=1.2, rotation=0.9, diffusion=2.0,
                        background=1.5)


def test_model_mismatch_is_the_same_in_the_fused_kernel_and_the_reference():
    base = dataclasses.replace(_ml(EpisodeConfig(duration_s=0.5, motion=MotionConfig(5.0))),
                               ml_model_scale=MISMATCH)
    fused = _assert_fused_equals_reference(base)
    calibrated = evaluate_batch(config_to_theta(base),
                                dataclasses.replace(base, ml_model_scale=MlModelScale()),
                                np.arange(6), backend="fused", threads=1).metrics
    assert not np.allclose(calibrated.error_xyz_nm, fused.error_xyz_nm)


def test_a_grossly_wrong_model_loses_the_particle_sooner():
    """Lobe distance and width off by 1.6x and rotation by 0.5x: the likelihood's peak is
    elsewhere; fixed seeds, 20 episodes of 2 s at D = 5."""
    base = _ml(EpisodeConfig(duration_s=2.0, motion=MotionConfig(5.0)))
    wrong = dataclasses.replace(base, ml_model_scale=MlModelScale(lobe_radius=1.6, sigma=1.6,
                                                                  rotation=0.5))
    seeds = np.arange(20)
    good = evaluate_batch(config_to_theta(base), base, seeds, threads=1).metrics
    bad = evaluate_batch(config_to_theta(base), wrong, seeds, threads=1).metrics
    assert bad.tracking_time_s.mean() < 0.5 * good.tracking_time_s.mean()


def test_bad_model_scale_is_refused_with_its_name():
    with pytest.raises(ConfigError, match=r"ml_model_scale.sigma = 0.0 is out of range"):
        MlModelScale(sigma=0.0)

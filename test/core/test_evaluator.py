"""The batch evaluator against the reference runner and the core functions it re-implements."""

import dataclasses

import numpy as np
import pytest

from dh_tracker_control.core import ControllerConfig, estimate
from dh_tracker_sim.core import ConfigError, MotionConfig, PsfConfig, ScanConfig, StageConfig
from dh_tracker_sim.core.instrument import expected_scan_counts
from dh_tracker_sim.core.physics import (
    brownian_trajectory_nm,
    poisson_inverse,
    scan_angles_rad,
    scan_points_nm,
)
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.evaluator import (
    HAVE_NUMBA,
    THETA_NAMES,
    config_to_theta,
    evaluate_batch,
    masked_estimate,
    masked_scan_rates,
    poisson_inverse_compact,
    poisson_inverse_fast,
    scan_tables,
    theta_to_config,
)

BACKENDS = ["numpy"] + (["numba"] if HAVE_NUMBA else [])
#: evaluate_batch backends: the numpy loop (two samplers) and the fused kernel.
EVAL_BACKENDS = BACKENDS + (["fused"] if HAVE_NUMBA else [])

# Several parameter sets with different n in one batch: the default (paper's optimum in
# the swapped reading), a few that track for a while and some that lose quickly.
THETAS = np.array([
    [22.565, 1200.0, 15, 971.9, 62.19],
    [50.0, 900.0, 30, 1100.0, 150.0],
    [10.0, 1200.0, 70, 700.0, 20.0],
    [90.0, 700.0, 16, 1200.0, 200.0],
    [30.0, 1000.0, 41, 800.0, 100.0],
])


def _fields_equal(batch_metrics, reference, rows):
    for f in dataclasses.fields(reference):
        got = getattr(batch_metrics, f.name)[rows]
        want = getattr(reference, f.name)
        assert got.dtype == want.dtype, f.name
        np.testing.assert_array_equal(got, want, err_msg=f.name, strict=True)


@pytest.mark.parametrize("backend", EVAL_BACKENDS)
def test_rows_equal_run_episodes_bit_for_bit(backend):
    base = EpisodeConfig(duration_s=0.25, motion=MotionConfig(diffusion_um2_per_s=3.0))
    seeds = np.array([0, 7, 11])
    ev = evaluate_batch(THETAS, base, seeds, backend=backend)
    assert ev.metrics.tracking_time_s.shape == (THETAS.shape[0] * seeds.size,)
    for p, theta in enumerate(THETAS):
        ref = run_episodes(theta_to_config(theta, base), seeds).metrics
        _fields_equal(ev.metrics, ref, slice(p * seeds.size, (p + 1) * seeds.size))
    # Both losses and full-length episodes are covered.
    t = ev.grid("tracking_time_s")
    assert (t == 0.25).any() and (t < 0.05).any()


@pytest.mark.parametrize("backend", EVAL_BACKENDS)
def test_single_row_and_literal_reading_equal_run_episodes(backend):
    base = EpisodeConfig(
        duration_s=0.2,
        psf=PsfConfig(rotation_rad_per_nm=0.002, background_counts=2.0),
        stage=StageConfig(bandwidth_xy_hz=3000.0, bandwidth_z_hz=800.0),
        controller=ControllerConfig(k1_nm_per_count=1.5, k2_nm_per_count=2.5, xy_error_sign=1),
        motion=MotionConfig(diffusion_um2_per_s=2.0))
    seeds = [3, 5]
    for reading in ("swapped", "literal"):
        theta = np.array([40.0, 1000.0, 24, 900.0, 80.0])
        ev = evaluate_batch(theta, base, seeds, geometry_reading=reading, backend=backend)
        ref = run_episodes(theta_to_config(theta, base, reading), seeds).metrics
        _fields_equal(ev.metrics, ref, slice(None))


@pytest.mark.parametrize("backend", EVAL_BACKENDS)
def test_given_trajectories_and_keeping_lost_rows_give_the_same_metrics(backend):
    base = EpisodeConfig(duration_s=0.2, motion=MotionConfig(diffusion_um2_per_s=4.0))
    seeds = np.array([1, 2])
    traj = brownian_trajectory_nm(seeds, 400, 4.0, base.scan.period_s)
    a = evaluate_batch(THETAS, base, seeds, traj, backend=backend)
    b = evaluate_batch(THETAS, base, seeds, drop_lost=False, backend=backend)
    c = evaluate_batch(THETAS, base, seeds, stop_on_loss=False, drop_lost=False,
                       backend=backend)
    for other in (b, c):
        _fields_equal(a.metrics, other.metrics, slice(None))
    assert a.scan_steps < b.scan_steps <= c.scan_steps
    assert c.scans_run == 400
    with pytest.raises(ValueError, match="trajectories_nm has shape"):
        evaluate_batch(THETAS, base, seeds, traj[:, :10])


@pytest.mark.parametrize("backend", EVAL_BACKENDS)
def test_stops_early_when_every_row_is_lost(backend):
    literal = EpisodeConfig(
        psf=PsfConfig(rotation_rad_per_nm=0.1),
        controller=ControllerConfig(z_error_sign=1, rotation_rad_per_nm=0.1),
        duration_s=2.0)
    theta = np.array([[22.565, 1200.0, 15, 971.9, 62.19]])
    ev = evaluate_batch(theta, literal, np.arange(4), geometry_reading="literal",
                        backend=backend)
    assert ev.metrics.lost.all()
    # The loop ends at the scan where the last row is lost.
    assert ev.scans_run == ev.metrics.tracked_scans.max() + 1 < n_scans_of(literal)
    ref = run_episodes(theta_to_config(theta[0], literal, "literal"), np.arange(4)).metrics
    _fields_equal(ev.metrics, ref, slice(None))


def n_scans_of(config):
    return int(round(config.duration_s * config.scan.rate_hz))


def test_theta_mapping_of_the_two_readings():
    base = EpisodeConfig()
    theta = np.array([30.0, 1100.0, 20, 800.0, 90.0])
    swapped = theta_to_config(theta, base)
    assert swapped.scan.scan_radius_nm == 1100.0 and swapped.psf.lobe_radius_nm == 800.0
    assert swapped.psf.peak_counts == 30.0 and swapped.scan.n_points == 20
    assert swapped.controller.k3_nm_per_rad == 90.0
    literal = theta_to_config(theta, base, "literal")
    assert literal.psf.lobe_radius_nm == 1100.0 and literal.scan.scan_radius_nm == 800.0
    for reading in ("swapped", "literal"):
        np.testing.assert_array_equal(config_to_theta(theta_to_config(theta, base, reading),
                                                      reading), theta)
    # The paper's printed optimum is the project's default in the swapped reading.
    np.testing.assert_array_equal(config_to_theta(base), [22.565, 1200.0, 15, 971.9, 62.19])
    assert len(THETA_NAMES) == 5


@pytest.mark.parametrize(("theta", "match"), [
    (np.zeros((2, 4)), r"theta has shape \(2, 4\)"),
    ([[20.0, 1000.0, 15.5, 900.0, 50.0]], r"n_points\) = 15.5 is not an integer"),
    ([[np.nan, 1000.0, 15, 900.0, 50.0]], r"theta\[0, 0\] \(G\) = nan is not finite"),
    ([[20.0, 1000.0, 2, 900.0, 50.0]], r"n_points = 2.0 is out of range"),
    ([[-1.0, 1000.0, 15, 900.0, 50.0]], r"peak_counts = -1.0 is out of range"),
])
def test_bad_theta_is_refused(theta, match):
    with pytest.raises(ValueError, match=match):
        evaluate_batch(theta, EpisodeConfig(duration_s=0.01), [0])


def test_bad_reading_and_backend_are_refused():
    theta = [20.0, 1000.0, 15, 900.0, 50.0]
    with pytest.raises(ValueError, match="geometry_reading = 'sideways'"):
        evaluate_batch(theta, EpisodeConfig(duration_s=0.01), [0], geometry_reading="sideways")
    with pytest.raises(ValueError, match="backend = 'cuda'"):
        evaluate_batch(theta, EpisodeConfig(duration_s=0.01), [0], backend="cuda")
    with pytest.raises(ConfigError):
        theta_to_config([20.0, 1000.0, 15, -5.0, 50.0], EpisodeConfig())


def test_masked_estimate_equals_estimate():
    rng = np.random.default_rng(0)
    n_row = np.array([15, 16, 8, 70, 33, 15])
    tables = scan_tables(n_row, np.pi / 4)
    n_max = n_row.max()
    counts = rng.poisson(rng.uniform(0.0, 30.0, (n_row.size, n_max)))
    counts[2] = 0                           # no photons: theta_hat = 0
    counts[5, :15] = 4                      # ties everywhere
    counts_padded = np.where(tables.mask, counts, 0)
    for padded_value in (counts_padded, np.where(tables.mask, counts, 99)):
        est = masked_estimate(padded_value, tables)
        for b, n in enumerate(n_row):
            ref = estimate(counts[b:b + 1, :n], scan_angles_rad(n), np.pi / 4)
            for got, want in zip(est, ref, strict=True):
                np.testing.assert_array_equal(got[b:b + 1], want, strict=False)
                assert got.dtype == want.dtype
    # Without padding, a whole batch at once.
    same = np.full(4, 15)
    c = rng.poisson(10.0, (4, 15))
    for got, want in zip(masked_estimate(c, scan_tables(same, 0.5)),
                         estimate(c, scan_angles_rad(15), 0.5), strict=True):
        np.testing.assert_array_equal(got, want, strict=True)


def test_masked_scan_rates_equal_expected_scan_counts():
    rng = np.random.default_rng(1)
    b = 12
    n_row = rng.integers(15, 71, b)
    tables = scan_tables(n_row, np.pi / 4)
    centre = rng.normal(0.0, 300.0, (b, 3))
    particle = centre + rng.normal(0.0, 300.0, (b, 3))
    peak = rng.uniform(5.0, 100.0, b)
    lobe = rng.uniform(700.0, 1200.0, b)
    radius = rng.uniform(700.0, 1200.0, b)
    off_x = radius[:, None] * np.cos(tables.angles_rad)
    off_y = radius[:, None] * np.sin(tables.angles_rad)
    rate = masked_scan_rates(centre, off_x, off_y, tables.mask, particle, peak, lobe, 200.0,
                             0.001, 1.0)
    for i in range(b):
        psf = PsfConfig(peak_counts=peak[i], lobe_radius_nm=lobe[i])
        scan = ScanConfig(n_points=int(n_row[i]), scan_radius_nm=radius[i])
        want = expected_scan_counts(centre[i], particle[i], psf, scan)
        np.testing.assert_array_equal(rate[i, :n_row[i]], want)
        np.testing.assert_array_equal(rate[i, n_row[i]:], 0.0)
        points = scan_points_nm(centre[i, :2], scan_angles_rad(int(n_row[i])), radius[i])
        np.testing.assert_array_equal(centre[i, 0] + off_x[i, :n_row[i]], points[:, 0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_poisson_samplers_equal_the_reference(backend):
    rng = np.random.default_rng(2)
    lam = np.concatenate([rng.uniform(0.0, 3.0, 4000), rng.uniform(0.0, 250.0, 1000),
                          np.zeros(98), [1e-300, 650.0]])
    u = rng.random(lam.size)
    u[:5] = 1.0 - 2.0**-53    # the CDF may saturate below these: the cap decides
    u[5:10] = 2.0**-54
    # Large arrays take the reference's loop, small ones its table of CDF terms.
    for sl in (slice(None), slice(0, 600), slice(4000, 4900)):
        want = poisson_inverse(lam[sl], u[sl])
        np.testing.assert_array_equal(poisson_inverse_compact(lam[sl], u[sl]), want)
        got = poisson_inverse_fast(lam[sl].reshape(-1, 3), u[sl].reshape(-1, 3), backend)
        np.testing.assert_array_equal(got, want.reshape(-1, 3))

"""Estimator signs, theta-hat, the controller, metrics and the reference episode runner."""

import dataclasses
import math

import numpy as np
import pytest

from dh_tracker_control.core import ControllerConfig, estimate, next_command_nm
from dh_tracker_sim.core import ConfigError, MotionConfig, PsfConfig, ScanConfig
from dh_tracker_sim.core.instrument import expected_scan_counts, measure_scan
from dh_tracker_sim.core.metrics import MetricsAccumulator, first_passage_time_s
from dh_tracker_sim.core.physics import brownian_trajectory_nm, scan_angles_rad
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch

PSF, SCAN = PsfConfig(), ScanConfig()


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("theta", np.linspace(0, np.pi, 7)[:-1])
def test_error_signal_increases_towards_a_displaced_particle(axis, theta):
    """At the default geometry (scan circle outside the lobes) e_x, e_y grow with the
    particle's displacement along x, y for every lobe orientation. (With an odd number of
    points the signal also has an orientation-dependent offset, so the slope, not the sign
    of one reading, is the property; docs/paper_study.md.)"""
    dz = -theta / PSF.rotation_rad_per_nm
    readings = []
    for shift in (+40.0, -40.0):
        particle = np.array([0.0, 0.0, dz])
        particle[axis] = shift
        counts = expected_scan_counts(np.zeros(3), particle, PSF, SCAN)
        est = estimate(counts, scan_angles_rad(SCAN.n_points))
        readings.append(float((est.e_x, est.e_y)[axis]))
    assert readings[0] > readings[1]


def test_error_signals_vanish_for_a_centred_particle_with_even_points():
    scan = ScanConfig(n_points=16)
    counts = expected_scan_counts(np.zeros(3), np.array([0.0, 0.0, -300.0]), PSF, scan)
    est = estimate(counts, scan_angles_rad(scan.n_points))
    assert abs(float(est.e_x)) < 1e-9 and abs(float(est.e_y)) < 1e-9


@pytest.mark.parametrize("dz_nm", [-1200.0, -500.0, -100.0, 0.0, 300.0, 1400.0])
def test_theta_hat_recovers_a_known_axial_offset(dz_nm):
    scan = ScanConfig(n_points=72)
    counts = expected_scan_counts(np.zeros(3), np.array([0.0, 0.0, dz_nm]), PSF, scan)
    est = estimate(counts, scan_angles_rad(scan.n_points))
    theta = -PSF.rotation_rad_per_nm * dz_nm
    wrapped = (theta + np.pi / 2) % np.pi - np.pi / 2
    # Peaks are found on the grid of scan points: within half a point spacing.
    assert abs(float(est.theta_hat) - wrapped) <= np.pi / scan.n_points + 1e-9


def test_theta_hat_with_photon_noise_tracks_the_offset_on_average():
    dz = -400.0   # theta = +0.4 rad
    seeds = np.arange(2000)
    counts = measure_scan(seeds, 0, np.zeros((seeds.size, 3)),
                          np.tile([0.0, 0.0, dz], (seeds.size, 1)), PSF, SCAN)
    theta_hat = estimate(counts, scan_angles_rad(SCAN.n_points)).theta_hat
    grid = 2 * np.pi / SCAN.n_points
    assert abs(np.median(theta_hat) - 0.4) <= grid / 2


def test_theta_hat_peaks_respect_minimum_separation():
    angles = scan_angles_rad(8)
    counts = np.array([[10, 9, 0, 0, 5, 0, 0, 0]])   # neighbour 45 deg away is allowed
    assert float(estimate(counts, angles).theta_hat[0]) == pytest.approx(
        (np.pi / 8 + np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2)
    est = estimate(counts, angles, min_peak_separation_rad=np.pi / 2)  # neighbour excluded
    assert float(est.theta_hat[0]) == pytest.approx(0.0, abs=1e-12)   # line 0 -> 180 deg


def test_controller_applies_signed_gains_to_the_scan_centre():
    cfg = ControllerConfig(k1_nm_per_count=2.0, k2_nm_per_count=3.0, k3_nm_per_rad=50.0)
    est = estimate(np.array([[0, 4, 0, 0]]), scan_angles_rad(4))   # all counts on +y point
    cmd = next_command_nm(np.array([[10.0, 20.0, 30.0]]), est, cfg)
    assert est.e_x[0] == 0 and est.e_y[0] == 4
    np.testing.assert_allclose(cmd, [[10.0, 20.0 + 12.0, 30.0 - 50.0 * est.theta_hat[0]]])
    flipped = next_command_nm(np.zeros((1, 3)), est, ControllerConfig(xy_error_sign=-1))
    assert flipped[0, 1] == pytest.approx(-2.0 * 4)


def test_z_loop_sign_moves_focus_towards_the_particle():
    particle = np.array([0.0, 0.0, 200.0])      # above the focal plane
    counts = expected_scan_counts(np.zeros(3), particle, PSF, SCAN)
    est = estimate(counts, scan_angles_rad(SCAN.n_points))
    assert next_command_nm(np.zeros(3), est, ControllerConfig())[..., 2] > 0
    assert next_command_nm(np.zeros(3), est, ControllerConfig(z_error_sign=1))[..., 2] < 0


@pytest.mark.slow
def test_first_passage_time_formula_and_monte_carlo():
    assert first_passage_time_s(1200.0, 1.0) == pytest.approx(0.24)
    # Brownian particles from the centre of a sphere: mean exit time R^2/(6D).
    radius, d, period = 300.0, 1.0, 2e-6
    tau = first_passage_time_s(radius, d)
    # 1000 particles, followed for up to 6 tau in blocks of tau / 4 (the Markov property: each
    # block starts where the last ended, with draws of its own seeds), only while inside.
    n, block = 1000, int(tau / period) // 4
    where, exit_step, inside = np.zeros((n, 3)), np.zeros(n, dtype=int), np.arange(n)
    for b in range(24):
        traj = brownian_trajectory_nm(b * n + inside, block + 1, d, period, where[inside])
        out = np.linalg.norm(traj[:, 1:], axis=-1) > radius
        left = out.any(axis=1)
        exit_step[inside[left]] = b * block + 1 + out[left].argmax(axis=1)
        where[inside] = traj[:, -1]
        inside = inside[~left]
        if inside.size == 0:
            break
    assert inside.size == 0
    exit_s = exit_step * period
    se = exit_s.std() / np.sqrt(exit_s.size)
    # Discrete monitoring overshoots by about 0.58 step lengths (Siegmund's correction).
    bias = 2 * 0.5826 * np.sqrt(2 * d * 1e6 * period) * radius / (6 * d * 1e6)
    assert abs(exit_s.mean() - (tau + bias)) < 5 * se


def test_metrics_accumulator_stops_at_first_loss():
    acc = MetricsAccumulator(2, gamma_nm=500.0)
    errors = [[[100, 0, 0], [0, 0, 400]], [[0, 300, 0], [0, 0, 600]], [[0, 0, 0], [0, 0, 0]]]
    for e in errors:
        acc.add(np.array(e, dtype=float), np.array([10, 20]))
    m = acc.result(0.5e-3, 15, 1.0)
    np.testing.assert_array_equal(m.tracked_scans, [3, 1])
    np.testing.assert_array_equal(m.lost, [False, True])
    assert m.tracking_time_s[1] == pytest.approx(0.5e-3)
    assert m.error_xy_nm[0] == pytest.approx((100 + 300 + 0) / 3)
    assert m.error_xyz_nm[1] == pytest.approx(400.0)
    np.testing.assert_allclose(m.mae_nm[1], [0, 0, 400])
    assert m.mean_counts_per_scan[1] == 20
    assert m.count_rate_kcps[1] == pytest.approx(40.0)


def test_add_one_is_add_of_one_row_bit_for_bit():
    # errors of a tracked particle, then a loss, then scans that must not count
    rng = np.random.default_rng(7)
    errors = rng.normal(0.0, 100.0, size=(400, 3))
    errors[300] = [0.0, 0.0, 500.0 + 1e-9]
    for lost_by in (None, np.nan):
        if lost_by is not None:
            errors[250, 2] = lost_by
        totals = rng.poisson(40, size=errors.shape[0])
        rows, one = MetricsAccumulator(1, 500.0), MetricsAccumulator(1, 500.0)
        for e, total in zip(errors, totals, strict=True):
            alive = rows.add(e[None, :], np.array([total]))
            assert one.add_one(*map(float, e), int(total)) == bool(alive[0])
        a, b = rows.result(0.5e-3, 15, 1.0), one.result(0.5e-3, 15, 1.0)
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(b, f.name), getattr(a, f.name), strict=True)
        assert b.tracked_scans[0] == (250 if lost_by is not None else 300)
    with pytest.raises(ValueError, match="one row"):
        MetricsAccumulator(2, 500.0).add_one(0.0, 0.0, 0.0, 1)


def test_same_seed_same_episode_independent_of_batch():
    cfg = EpisodeConfig(duration_s=0.25)
    a = run_episodes(cfg, [3, 8], record=True)
    b = run_episodes(cfg, [8], record=True)
    np.testing.assert_array_equal(a.trace.stage_nm[1], b.trace.stage_nm[0])
    np.testing.assert_array_equal(a.trace.counts[1], b.trace.counts[0])
    assert not np.array_equal(a.trace.counts[0], a.trace.counts[1])


def test_replayed_trajectory_gives_the_same_episode():
    cfg = EpisodeConfig(duration_s=0.25)
    own = run_episodes(cfg, [4], record=True)
    replay = run_episodes(cfg, [4], trajectories_nm=own.trace.particle_nm, record=True)
    np.testing.assert_array_equal(own.trace.command_nm, replay.trace.command_nm)
    with pytest.raises(ValueError, match="trajectories_nm has shape"):
        run_episodes(cfg, [4], trajectories_nm=np.zeros((1, 10, 3)))


@pytest.mark.slow
def test_default_reading_tracks_d1_for_30_s():
    # The batch evaluator's compiled closed loop: the same episodes as run_episodes, bit for
    # bit (test_kernels.py, test_evaluator.py), in a fraction of the time.
    config = EpisodeConfig(duration_s=30.0)
    m = evaluate_batch(config_to_theta(config), config, np.arange(4)).metrics
    np.testing.assert_array_equal(m.tracking_time_s, 30.0)
    assert not m.lost.any()
    # The paper reports E_xy = 76.5 nm and E_xyz = 104 nm for this run.
    assert 50 < np.mean(m.error_xy_nm) < 100
    assert 80 < np.mean(m.error_xyz_nm) < 150


def test_paper_literal_reading_loses_the_particle_quickly():
    literal = EpisodeConfig(
        psf=PsfConfig(lobe_radius_nm=1200.0, rotation_rad_per_nm=0.1),
        scan=ScanConfig(scan_radius_nm=971.9),
        controller=ControllerConfig(z_error_sign=1, rotation_rad_per_nm=0.1),
        duration_s=2.0)
    m = run_episodes(literal, np.arange(8)).metrics
    assert m.lost.all() and np.max(m.tracking_time_s) < 0.5


def test_bad_episode_config_is_refused():
    with pytest.raises(ConfigError, match=r"gamma_nm = 0\.0"):
        EpisodeConfig(gamma_nm=0.0)
    with pytest.raises(ConfigError, match="z_error_sign = 0"):
        ControllerConfig(z_error_sign=0)
    with pytest.raises(ConfigError, match=r"diffusion_um2_per_s = -1"):
        MotionConfig(diffusion_um2_per_s=-1)
    assert math.isfinite(first_passage_time_s(700.0, 10.0))

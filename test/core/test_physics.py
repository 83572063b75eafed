"""The instrument's physics: PSF geometry, photon statistics, Brownian motion, stage."""

import numpy as np
import pytest

from dh_tracker_sim.core import ConfigError, MotionConfig, PsfConfig, ScanConfig, StageConfig
from dh_tracker_sim.core.physics import (
    brownian_trajectory_nm,
    dh_intensity,
    lobe_angle_rad,
    lobe_centres_nm,
    poisson_inverse,
    stage_step_nm,
)
from dh_tracker_sim.core.rng import Stream, standard_normal, uniform

PSF = PsfConfig()


def intensity(points, particle, focus_z=0.0, psf=PSF):
    return dh_intensity(points, particle, focus_z, psf.peak_counts, psf.lobe_radius_nm,
                        psf.lobe_sigma_nm, psf.rotation_rad_per_nm)


def test_psf_is_point_symmetric_about_the_particle():
    rng = np.random.default_rng(1)
    particle = np.array([120.0, -80.0, 250.0])
    offsets = rng.uniform(-2000, 2000, size=(50, 2))
    a = intensity(particle[:2] + offsets, particle)
    b = intensity(particle[:2] - offsets, particle)
    np.testing.assert_allclose(a, b, rtol=1e-12)


def test_lobes_are_two_r_apart_and_peak_at_g():
    particle = np.array([10.0, 20.0, -300.0])
    theta = lobe_angle_rad(particle[2], 0.0, PSF.rotation_rad_per_nm)
    lobes = lobe_centres_nm(particle, theta, PSF.lobe_radius_nm)
    assert np.linalg.norm(lobes[0] - lobes[1]) == pytest.approx(2 * PSF.lobe_radius_nm)
    np.testing.assert_allclose(lobes.mean(axis=0), particle[:2])
    # Each lobe centre sees G (plus a negligible tail of the other lobe).
    peak = intensity(lobes, particle)
    tail = PSF.peak_counts * np.exp(-(2 * PSF.lobe_radius_nm) ** 2 / (2 * PSF.lobe_sigma_nm**2))
    np.testing.assert_allclose(peak, PSF.peak_counts + tail, rtol=1e-12)
    # Intensity decays away from a lobe centre: eq. (2) needs its minus sign.
    assert intensity([lobes[0] + [300.0, 0.0]], particle)[0] < peak[0]


@pytest.mark.parametrize("dz_nm", [-600.0, -150.0, 0.0, 200.0, 900.0])
def test_lobes_rotate_with_axial_offset_from_the_focal_plane(dz_nm):
    focus = 500.0
    particle = np.array([0.0, 0.0, focus + dz_nm])
    theta = lobe_angle_rad(particle[2], focus, PSF.rotation_rad_per_nm)
    assert theta == pytest.approx(-PSF.rotation_rad_per_nm * dz_nm)
    lobes = lobe_centres_nm(particle, theta, PSF.lobe_radius_nm)
    direction = lobes[0] - lobes[1]
    assert np.arctan2(direction[1], direction[0]) == pytest.approx(theta)


@pytest.mark.parametrize("rate", [0.05, 1.0, 3.7, 22.5, 150.0])
def test_poisson_inverse_mean_and_variance(rate):
    n = 200_000
    u = uniform(7, Stream.PHOTONS, 0, np.arange(n))
    k = poisson_inverse(np.full(n, rate), u)
    # Standard errors of the sample mean and sample variance of a Poisson sample.
    se_mean = np.sqrt(rate / n)
    se_var = np.sqrt((rate + 2 * rate**2) / n)
    assert abs(k.mean() - rate) < 5 * se_mean
    assert abs(k.var(ddof=1) - rate) < 5 * se_var
    assert k.min() >= 0


def test_poisson_inverse_is_elementwise():
    rates = np.array([0.5, 10.0, 80.0])
    u = np.array([0.3, 0.999, 0.01])
    together = poisson_inverse(rates, u)
    alone = [poisson_inverse(rates[i:i + 1], u[i:i + 1])[0] for i in range(3)]
    assert together.tolist() == alone


def test_uniform_streams_are_in_unit_interval_and_uncorrelated():
    idx = np.arange(100_000)
    a = uniform(3, Stream.PHOTONS, 5, idx)
    b = uniform(3, Stream.MOTION_RADIUS, 5, idx)
    c = uniform(4, Stream.PHOTONS, 5, idx)
    assert 0.0 < a.min() and a.max() < 1.0
    se = np.sqrt(1 / 12 / idx.size)
    assert abs(a.mean() - 0.5) < 5 * se
    # Correlation of independent samples has standard error 1/sqrt(n).
    for other in (b, c):
        assert abs(np.corrcoef(a, other)[0, 1]) < 5 / np.sqrt(idx.size)


def test_standard_normal_moments():
    z = standard_normal(11, 0, np.arange(100_000))
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)


def test_brownian_msd_is_6dt():
    d, period, steps, batch = 2.0, 5e-4, 101, 4000
    traj = brownian_trajectory_nm(np.arange(batch), steps, d, period)
    assert traj.shape == (batch, steps, 3)
    np.testing.assert_array_equal(traj[:, 0], 0.0)
    t = (steps - 1) * period
    sq = np.sum(traj[:, -1] ** 2, axis=1)
    expected = 6 * d * 1e6 * t   # nm^2
    # |x|^2 = s^2 chi^2_3 with s^2 = 2 D t: variance 6 s^4 = expected^2 * 2/3.
    se = expected * np.sqrt(2 / 3 / batch)
    assert abs(sq.mean() - expected) < 5 * se


def test_same_seed_same_trajectory_and_batch_independence():
    a = brownian_trajectory_nm(np.array([5, 9]), 50, 1.0, 5e-4)
    b = brownian_trajectory_nm(9, 50, 1.0, 5e-4)
    np.testing.assert_array_equal(a[1], b)
    assert not np.array_equal(a[0], a[1])


def test_stage_ideal_lag_and_travel_limits():
    pos = np.zeros(3)
    cmd = np.array([100.0, -50.0, 10.0])
    np.testing.assert_array_equal(stage_step_nm(pos, cmd, 1.0, 1.0, 1e5, 1e5), cmd)
    cfg = StageConfig(bandwidth_xy_hz=100.0, bandwidth_z_hz=10.0)
    lag_xy, lag_z = cfg.lag_factors(5e-4)
    assert lag_xy == pytest.approx(1 - np.exp(-2 * np.pi * 100 * 5e-4))
    step = stage_step_nm(pos, cmd, lag_xy, lag_z, 1e5, 1e5)
    np.testing.assert_allclose(step, cmd * [lag_xy, lag_xy, lag_z])
    for _ in range(2000):
        pos = stage_step_nm(pos, cmd, lag_xy, lag_z, 1e5, 1e5)
    np.testing.assert_allclose(pos, cmd, atol=1e-6)
    clipped = stage_step_nm(np.zeros(3), [5e5, -5e5, 2e3], 1.0, 1.0, 1e5, 1e3)
    np.testing.assert_array_equal(clipped, [1e5, -1e5, 1e3])


@pytest.mark.parametrize(
    ("factory", "name", "value"),
    [
        (lambda v: MotionConfig(diffusion_um2_per_s=v), "diffusion_um2_per_s", -1.0),
        (lambda v: ScanConfig(n_points=v), "n_points", 2),
        (lambda v: ScanConfig(n_points=v), "n_points", 7.5),
        (lambda v: ScanConfig(scan_radius_nm=v), "scan_radius_nm", 0.0),
        (lambda v: PsfConfig(lobe_sigma_nm=v), "lobe_sigma_nm", -3.0),
        (lambda v: PsfConfig(peak_counts=v), "peak_counts", float("nan")),
        (lambda v: StageConfig(bandwidth_xy_hz=v), "bandwidth_xy_hz", -1.0),
    ],
)
def test_bad_config_names_parameter_value_and_range(factory, name, value):
    with pytest.raises(ConfigError) as info:
        factory(value)
    message = str(info.value)
    assert name in message and repr(value) in message and "expected" in message

"""Particle motion, the double-helix PSF, photon counting and the stage, batch-first.

All functions are pure and vectorised over leading batch axes (episodes). Lengths are in
nm. Parameters may be scalars or arrays broadcastable against the batch axes, so a batch
of episodes can run with one configuration each.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .rng import Stream, standard_normal, uniform

__all__ = [
    "brownian_trajectory_nm",
    "dh_intensity",
    "draw_counts",
    "lobe_angle_rad",
    "lobe_centres_nm",
    "poisson_inverse",
    "scan_angles_rad",
    "scan_points_nm",
    "stage_step_nm",
    "step_std_nm",
]

Array = NDArray[np.float64]


def step_std_nm(diffusion_um2_per_s: ArrayLike, period_s: float) -> Array:
    """Per-axis standard deviation of one Brownian step, sqrt(2 D T), nm."""
    return np.sqrt(2.0 * np.asarray(diffusion_um2_per_s, dtype=float) * 1e6 * period_s)


def brownian_trajectory_nm(
    seed: ArrayLike,
    n_steps: int,
    diffusion_um2_per_s: ArrayLike,
    period_s: float,
    start_nm: ArrayLike = (0.0, 0.0, 0.0),
) -> Array:
    """Particle positions x_p[0..n_steps-1] under eq. (1), x_p[k+1] = x_p[k] + W[k].

    Args:
        seed: Episode seed(s), shape ``(B,)`` or scalar.
        n_steps: Number of positions (x_p[0] = start).
        diffusion_um2_per_s: D, scalar or shape ``(B,)``.
        period_s: T, s.
        start_nm: x_p[0], shape ``(3,)`` or ``(B, 3)``.

    Returns:
        Positions, shape ``(B, n_steps, 3)`` (``(n_steps, 3)`` for a scalar seed), nm.
    """
    seed = np.asarray(seed)
    scalar = seed.ndim == 0
    seeds = np.atleast_1d(seed)
    steps = np.arange(n_steps - 1, dtype=np.uint64)
    noise = standard_normal(seeds[:, None, None], steps[None, :, None],
                            np.arange(3, dtype=np.uint64)[None, None, :])
    sigma = step_std_nm(np.broadcast_to(diffusion_um2_per_s, seeds.shape), period_s)
    increments = noise * sigma[:, None, None]
    start = np.broadcast_to(np.asarray(start_nm, dtype=float), (seeds.size, 3))
    out = np.empty((seeds.size, n_steps, 3))
    out[:, 0] = start
    np.cumsum(increments, axis=1, out=out[:, 1:])
    out[:, 1:] += start[:, None, :]
    return out[0] if scalar else out


def scan_angles_rad(n_points: int) -> Array:
    """Angles of the scan points, 2 pi i / n, rad, counter-clockwise from +x."""
    return 2.0 * np.pi * np.arange(n_points) / n_points


def scan_points_nm(centre_xy_nm: ArrayLike, angles_rad: ArrayLike, radius_nm: ArrayLike) -> Array:
    """Points on the scan circle, shape ``centre.shape[:-1] + (n, 2)``, nm."""
    centre = np.asarray(centre_xy_nm, dtype=float)
    angles = np.asarray(angles_rad, dtype=float)
    radius = np.asarray(radius_nm, dtype=float)[..., None]
    x = centre[..., 0:1] + radius * np.cos(angles)
    y = centre[..., 1:2] + radius * np.sin(angles)
    return np.stack([x, y], axis=-1)


def lobe_angle_rad(particle_z_nm: ArrayLike, focus_z_nm: ArrayLike,
                   rotation_rad_per_nm: ArrayLike) -> Array:
    """Eq. (4): theta = -k_theta (z_p - z_focus), rad. The axial offset is measured from the
    focal plane, which moves with the piezo."""
    offset = np.asarray(particle_z_nm, dtype=float) - np.asarray(focus_z_nm, dtype=float)
    return -np.asarray(rotation_rad_per_nm, dtype=float) * offset


def lobe_centres_nm(particle_nm: ArrayLike, theta_rad: ArrayLike,
                    lobe_radius_nm: ArrayLike) -> Array:
    """Eq. (3): lobe centres x_{1,2} = x_p(xy) +/- R (cos theta, sin theta).

    Returns:
        shape ``batch + (2, 2)``: [lobe, xy], nm.
    """
    particle = np.asarray(particle_nm, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    radius = np.asarray(lobe_radius_nm, dtype=float)
    offset = np.stack([radius * np.cos(theta), radius * np.sin(theta)], axis=-1)
    xy = particle[..., :2]
    return np.stack([xy + offset, xy - offset], axis=-2)


def dh_intensity(
    points_nm: ArrayLike,
    particle_nm: ArrayLike,
    focus_z_nm: ArrayLike,
    peak_counts: ArrayLike,
    lobe_radius_nm: ArrayLike,
    lobe_sigma_nm: ArrayLike,
    rotation_rad_per_nm: ArrayLike,
) -> Array:
    """Eq. (2) with the exponent's minus sign: expected signal counts at each point.

    I(x) = G sum_j exp(-|x - x_j|^2 / (2 sigma^2)).

    Args:
        points_nm: measurement points, shape ``batch + (n, 2)``.
        particle_nm: particle position, shape ``batch + (3,)``.
        focus_z_nm: focal plane position, shape ``batch``.
        peak_counts, lobe_radius_nm, lobe_sigma_nm, rotation_rad_per_nm: PSF parameters,
            scalars or shape ``batch``.

    Returns:
        Expected signal counts, shape ``batch + (n,)``.
    """
    particle = np.asarray(particle_nm, dtype=float)
    theta = lobe_angle_rad(particle[..., 2], focus_z_nm, rotation_rad_per_nm)
    lobes = lobe_centres_nm(particle, theta, lobe_radius_nm)        # batch + (2, 2)
    points = np.asarray(points_nm, dtype=float)[..., None, :, :]    # batch + (1, n, 2)
    d2 = np.sum((points - lobes[..., :, None, :]) ** 2, axis=-1)     # batch + (2, n)
    inv_two_var = 1.0 / (2.0 * np.asarray(lobe_sigma_nm, dtype=float) ** 2)
    gauss = np.exp(-d2 * np.asarray(inv_two_var)[..., None, None])
    return np.asarray(peak_counts, dtype=float)[..., None] * (gauss[..., 0, :] + gauss[..., 1, :])


def poisson_inverse(rate: ArrayLike, u: ArrayLike) -> NDArray[np.int64]:
    """Poisson(rate) by inverse transform of the uniforms ``u``.

    k is the number of terms j >= 0 whose CDF F_j = sum_{i<=j} p_i lies below u, with
    p_0 = exp(-rate) and p_j = p_{j-1} * (rate / j), summed in order. The value at one
    element depends on that element's rate and uniform alone, never on the rest of the
    batch, whichever of the two evaluation strategies below runs. Rates must stay below
    ~700 so that exp(-rate) is representable.
    """
    lam, u = np.broadcast_arrays(np.asarray(rate, dtype=float), np.asarray(u, dtype=float))
    peak = float(np.max(lam, initial=0.0))
    # The CDF reaches u within rate + 12 sqrt(rate) + 20 terms except with probability below
    # 1e-30 (far below float64 resolution); the cap also guards against rounding.
    limit = int(peak + 12.0 * np.sqrt(peak) + 20.0)
    if lam.size * limit <= 65_536:
        # Small batches (one scan): the whole CDF table at once, no Python loop.
        terms = np.empty(lam.shape + (limit,))
        terms[..., 0] = np.exp(-lam)
        terms[..., 1:] = lam[..., None] / np.arange(1, limit)
        cdf = np.cumsum(np.cumprod(terms, axis=-1), axis=-1)
        return np.count_nonzero(u[..., None] > cdf, axis=-1).astype(np.int64)
    p = np.exp(-lam)
    cdf = p.copy()
    k = np.zeros(lam.shape, dtype=np.int64)
    active = u > cdf
    j = 0
    while active.any() and j < limit - 1:
        j += 1
        k += active
        p = p * (lam / j)
        cdf = cdf + p
        active &= u > cdf
    return k + active


def draw_counts(seed: ArrayLike, step: ArrayLike, expected_counts: ArrayLike) -> NDArray[np.int64]:
    """Eq. (5): photon counts ~ Poisson(I + N_B) at each scan point, from the photon stream.

    Args:
        seed: Episode seed(s), shape ``batch`` (or scalar).
        step: Scan index k, scalar or shape ``batch``.
        expected_counts: I + N_B, shape ``batch + (n,)``.
    """
    rate = np.asarray(expected_counts, dtype=float)
    index = np.arange(rate.shape[-1], dtype=np.uint64)
    u = uniform(np.asarray(seed)[..., None], Stream.PHOTONS, np.asarray(step)[..., None], index)
    return poisson_inverse(rate, u)


def stage_step_nm(
    position_nm: ArrayLike,
    command_nm: ArrayLike,
    lag_xy: float,
    lag_z: float,
    travel_xy_nm: float,
    travel_z_nm: float,
) -> Array:
    """One step of the galvo/piezo model: clip the command to the travel, then move a
    fraction ``lag`` of the way there (1 = ideal actuator).

    Returns:
        The new actual position, shape of ``position_nm`` (``batch + (3,)``), nm.
    """
    position = np.asarray(position_nm, dtype=float)
    limits = np.array([travel_xy_nm, travel_xy_nm, travel_z_nm])
    target = np.clip(np.asarray(command_nm, dtype=float), -limits, limits)
    gains = np.array([lag_xy, lag_xy, lag_z])
    if np.all(gains == 1.0):
        return target
    return position + gains * (target - position)

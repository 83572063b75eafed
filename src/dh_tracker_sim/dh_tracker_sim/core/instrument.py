"""The simulated instrument's measurement: one circular scan of photon counts."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import PsfConfig, ScanConfig
from .physics import dh_intensity, draw_counts, scan_angles_rad, scan_points_nm
from .rng import Stream, _mix_int

__all__ = ["SingleScanMeasurer", "expected_scan_counts", "measure_scan"]

_TWO_TO_MINUS_52 = 2.0**-52


def expected_scan_counts(
    stage_nm: ArrayLike, particle_nm: ArrayLike, psf: PsfConfig, scan: ScanConfig
) -> NDArray[np.float64]:
    """Expected counts I + N_B at the scan points around the stage position.

    Args:
        stage_nm: scan centre (x, y) and focal plane z, shape ``batch + (3,)``, nm.
        particle_nm: particle position, shape ``batch + (3,)``, nm.

    Returns:
        shape ``batch + (n_points,)``, counts.
    """
    stage = np.asarray(stage_nm, dtype=float)
    points = scan_points_nm(stage[..., :2], scan_angles_rad(scan.n_points), scan.scan_radius_nm)
    signal = dh_intensity(points, particle_nm, stage[..., 2], psf.peak_counts,
                          psf.lobe_radius_nm, psf.lobe_sigma_nm, psf.rotation_rad_per_nm)
    return signal + psf.background_counts


def measure_scan(
    seed: ArrayLike, step: ArrayLike, stage_nm: ArrayLike, particle_nm: ArrayLike,
    psf: PsfConfig, scan: ScanConfig,
) -> NDArray[np.int64]:
    """Photon counts of scan ``step`` for episode(s) ``seed``, eq. (5).

    Returns:
        shape ``batch + (n_points,)``, counts.
    """
    return draw_counts(seed, step, expected_scan_counts(stage_nm, particle_nm, psf, scan))


class SingleScanMeasurer:
    """:func:`measure_scan` for one scan of one episode, in Python floats and ints.

    For the few points of one scan numpy's per-call overhead dominates (~100 us for
    n = 15); this evaluates the same expression element by element with the same IEEE
    operations in the same order (~15 us), and leaves every transcendental function
    (cos, sin, exp) to the same numpy ufuncs as the batch path, so the counts are
    identical to :func:`measure_scan`'s (test/core/test_fastpath.py checks it).
    Per-configuration constants (the scan circle's offsets) are computed once.
    """

    def __init__(self, psf: PsfConfig, scan: ScanConfig) -> None:
        angles = scan_angles_rad(scan.n_points)
        radius = np.asarray(scan.scan_radius_nm, dtype=float)[..., None]
        # scan_points_nm: centre + radius * cos(angle), radius * cos(angle) first
        self._dx = (radius * np.cos(angles)).tolist()
        self._dy = (radius * np.sin(angles)).tolist()
        self._n = scan.n_points
        self._neg_k = float(-np.asarray(psf.rotation_rad_per_nm, dtype=float))
        self._lobe_radius = float(psf.lobe_radius_nm)
        self._inv_two_var = float(1.0 / (2.0 * np.asarray(psf.lobe_sigma_nm, dtype=float) ** 2))
        self._peak = float(psf.peak_counts)
        self._background = float(psf.background_counts)

    def expected(self, stage_nm: Sequence[float], particle_nm: Sequence[float]) -> list[float]:
        """:func:`expected_scan_counts` for one scan: I + N_B at each point, counts."""
        sx, sy, sz = (float(v) for v in stage_nm)
        px, py, pz = (float(v) for v in particle_nm)
        theta = self._neg_k * (pz - sz)
        ox = self._lobe_radius * float(np.cos(theta))
        oy = self._lobe_radius * float(np.sin(theta))
        l1x, l1y, l2x, l2y = px + ox, py + oy, px - ox, py - oy
        inv = self._inv_two_var
        exponents = []
        for dx, dy in zip(self._dx, self._dy, strict=True):
            x, y = sx + dx, sy + dy
            a, b = x - l1x, y - l1y
            exponents.append(-(a * a + b * b) * inv)
        for dx, dy in zip(self._dx, self._dy, strict=True):
            x, y = sx + dx, sy + dy
            a, b = x - l2x, y - l2y
            exponents.append(-(a * a + b * b) * inv)
        gauss = np.exp(np.array(exponents)).tolist()
        n, peak, background = self._n, self._peak, self._background
        return [peak * (gauss[i] + gauss[n + i]) + background for i in range(n)]

    def counts(self, seed: int, step: int, stage_nm: Sequence[float],
               particle_nm: Sequence[float]) -> list[int]:
        """:func:`measure_scan` for one scan: photon counts at the n points."""
        rates = self.expected(stage_nm, particle_nm)
        peak = max(max(rates), 0.0)
        limit = int(peak + 12.0 * math.sqrt(peak) + 20.0)
        p0 = np.exp(-np.array(rates)).tolist()
        prefix = _mix_int(_mix_int(_mix_int(int(seed)) ^ Stream.PHOTONS) ^ int(step))
        out = []
        for i, (lam, p) in enumerate(zip(rates, p0, strict=True)):
            u = (float(_mix_int(prefix ^ i) >> 12) + 0.5) * _TWO_TO_MINUS_52
            # poisson_inverse: the number of CDF terms F_j below u (F is non-decreasing,
            # so the count stops at the first F_j >= u), at most ``limit``.
            cdf, k = p, 0
            while u > cdf:
                k += 1
                if k == limit:
                    break
                p = p * (lam / k)
                cdf = cdf + p
            out.append(k)
        return out

"""The simulated instrument's measurement: one circular scan of photon counts."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import PsfConfig, ScanConfig
from .physics import dh_intensity, draw_counts, scan_angles_rad, scan_points_nm

__all__ = ["expected_scan_counts", "measure_scan"]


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

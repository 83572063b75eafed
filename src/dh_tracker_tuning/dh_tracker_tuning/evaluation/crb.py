"""Information limit: the Cramér-Rao bound of one scan and the tracking time it allows.

For a loop that moves the scan centre onto each scan's estimate (one scan of delay), the
tracking error at scan k+1 is (estimate error of scan k) - (the particle's step):
e = eta + xi, eta ~ N(0, C) (C: the estimator's covariance, >= the CRB F^-1 for an
unbiased estimator), xi ~ N(0, 2 D T I). The loop is lost at the first scan with |e| > gamma,
so with independent scans the tracking time is geometric with the per-scan loss
probability p = P(|e| > gamma), and mean T = T_scan (1 - (1 - p)^K) / p for K scans.

* ``crb`` loop: C = the CRB of one scan at zero offset (the single-scan information limit);
* ``brownian floor``: C = 0, a perfect estimator: no tracker with one scan of delay does
  better (a tracker that pools scans can beat the ``crb`` loop, never this one).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import erfc

from dh_tracker_control.core.ml_tracker import PsfModel, crb_nm, fisher_information

__all__ = ["loop_mean_time_s", "loss_probability", "scan_crb_nm"]


def scan_crb_nm(theta: ArrayLike, lobe_sigma_nm: float = 200.0,
                rotation_rad_per_nm: float = 0.001, background_counts: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """(per-axis CRB std (3,), CRB covariance (3, 3)) of one scan at zero offset for
    Theta = [G, R (scan radius), n, r_scan (lobe distance), k3] (the swapped reading)."""
    g, scan_r, n, lobe_r, _ = (float(v) for v in theta)
    a = 2 * np.pi * np.arange(int(n)) / int(n)
    model = PsfModel(g, lobe_r, lobe_sigma_nm, rotation_rad_per_nm, background_counts)
    ox, oy = scan_r * np.cos(a), scan_r * np.sin(a)
    info = fisher_information(np.zeros((1, 3)), ox[None], oy[None], model)[0]
    return crb_nm(ox[None], oy[None], model), np.linalg.inv(info)


def loss_probability(cov_nm2: ArrayLike, gamma_nm: float = 500.0, grid: int = 801) -> float:
    """P(|e| > gamma) for e ~ N(0, cov) in 3D.

    Quadrature of the *outside* probability over the two largest principal axes (the third
    analytic: erfc of the remaining half-height), so a small p keeps its relative accuracy.
    """
    w = np.sort(np.clip(np.linalg.eigvalsh(np.asarray(cov_nm2, dtype=float)), 1e-12, None))
    s3, s2, s1 = np.sqrt(w)          # s1 largest
    half = gamma_nm + 8.0 * s1
    x = np.linspace(-half, half, grid)
    h = x[1] - x[0]
    xx, yy = np.meshgrid(x, x, indexing="ij")
    rest = gamma_nm**2 - xx**2 - yy**2
    zmax = np.sqrt(np.clip(rest, 0.0, None))
    outside_z = np.where(rest > 0, erfc(zmax / (math.sqrt(2) * s3)), 1.0)
    dens = np.exp(-0.5 * (xx / s1) ** 2 - 0.5 * (yy / s2) ** 2) / (2 * np.pi * s1 * s2)
    return float(min(1.0, max(0.0, np.sum(dens * outside_z) * h * h)))


def loop_mean_time_s(estimate_cov_nm2: ArrayLike, d_um2_per_s: float, period_s: float = 5e-4,
                     t_max_s: float = 30.0, gamma_nm: float = 500.0) -> float:
    """Mean T of the one-scan-delay loop with estimator covariance ``estimate_cov_nm2``."""
    q = 2 * d_um2_per_s * 1e6 * period_s
    p = loss_probability(np.asarray(estimate_cov_nm2, dtype=float) + q * np.eye(3), gamma_nm)
    k = int(round(t_max_s / period_s))
    if p <= 0:
        return float(k * period_s)
    return float(period_s * -math.expm1(k * math.log1p(-p)) / p)

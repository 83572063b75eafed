"""A second estimator-controller: Poisson MAP offset from all n counts, filtered over scans.

The paper's estimator (:mod:`.tracker`) reduces a scan to three numbers: two half-sum
differences and the angle between the two brightest points. This one uses every count and
a model of the DH-PSF: the expected count at scan point i, offset q_i from the scan centre,
for a particle at offset delta = (dx, dy, dz) from the centre (x, y, focal z) is

    lambda_i(delta) = G [exp(-|q_i - d - R u|^2 / 2 s^2) + exp(-|q_i - d + R u|^2 / 2 s^2)] + N_B,
    d = (dx, dy),  u = (cos t, sin t),  t = -k_theta dz,

the estimator's *own* model of the instrument (:class:`PsfModel`: G, R, sigma, k_theta, N_B
are its parameters, calibrated to the instrument, not imported from the simulator).

Per scan it maximises the Poisson log-likelihood sum_i c_i log lambda_i - lambda_i plus a
Gaussian prior on delta (the previous scan's posterior moved by the Brownian step 2 D T per
axis and the drift estimate), by ``iterations`` Fisher-scoring steps from the prior mean
(each step clipped to ``max_step_nm`` per axis). That is an iterated extended Kalman filter
over scans with the motion model x[k+1] = x[k] + v + w, w ~ N(0, 2 D T I). The drift v
(nm per scan) is an integral term: v += velocity_gain * innovation.

Control: the stage is commanded to the predicted particle position for the scan the
command will act on: with a loop delay of m scans (the command answering scan k acts on
scan k + 1 + m) that is x_hat + (m + 1) v (gain 1 on the estimate, "deadbeat"; m = 0: the
next scan, x_hat + v). The filter's state is the particle position
in the stage frame, so a scan whose centre is not where it was commanded (stage lag,
clipping, a restarted stage) is handled: the prior offset is x_hat + v - centre.

Everything here is numpy on batches ``(B, ...)``; :class:`SingleScanMl` is the node's
one-scan wrapper; :mod:`.kernels` has the compiled twin used by the fused evaluator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_common.core.validation import check_int_range, check_range

__all__ = [
    "MlSettings",
    "MlTracker",
    "PsfModel",
    "SingleScanMl",
    "crb_nm",
    "expected_and_gradient",
    "fisher_information",
    "inverse3_into",
    "map_offset",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PsfModel:
    """The DH-PSF model the estimator assumes (eqs. 2-4 of the paper, as it reads them).

    Attributes:
        peak_counts: G, expected counts at a lobe centre per scan point.
        lobe_radius_nm: distance particle -> lobe centre, nm.
        lobe_sigma_nm: lobe standard deviation, nm.
        rotation_rad_per_nm: k_theta in t = -k_theta (z_p - z_focus), rad/nm.
        background_counts: N_B per scan point.
    """

    peak_counts: float = 22.565
    lobe_radius_nm: float = 971.9
    lobe_sigma_nm: float = 200.0
    rotation_rad_per_nm: float = 0.001
    background_counts: float = 1.0

    def __post_init__(self) -> None:
        check_range("ml_peak_counts", self.peak_counts, 0.0, 1e4, low_open=True)
        check_range("ml_lobe_radius_nm", self.lobe_radius_nm, 0.0, 1e5, low_open=True)
        check_range("ml_lobe_sigma_nm", self.lobe_sigma_nm, 0.0, 1e5, low_open=True)
        check_range("ml_rotation_rad_per_nm", self.rotation_rad_per_nm, 0.0, 10.0,
                    low_open=True)
        check_range("ml_background_counts", self.background_counts, 0.0, 1e4, low_open=True)


@dataclass(frozen=True)
class MlSettings:
    """Filter settings of the ML estimator-controller.

    Attributes:
        diffusion_um2_per_s: D the motion model assumes, um^2/s (prior growth 2 D T per axis).
        period_s: T, the scan period, s.
        iterations: Fisher-scoring steps per scan.
        max_step_nm: clip of each step per axis, nm.
        initial_sigma_nm: prior std of the first scan's offset per axis, nm.
        velocity_gain: drift integral gain (0: no drift term).
        delay_scans: the loop's delay m: the command is the prediction m + 1 scans ahead.
    """

    diffusion_um2_per_s: float = 1.0
    period_s: float = 5e-4
    iterations: int = 3
    max_step_nm: float = 300.0
    initial_sigma_nm: float = 100.0
    velocity_gain: float = 0.0
    delay_scans: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay_scans",
                           check_int_range("loop_delay_scans", self.delay_scans, 0, 10_000))
        check_range("ml_diffusion_um2_per_s", self.diffusion_um2_per_s, 0.0, 1e3)
        check_range("ml_period_s", self.period_s, 0.0, 10.0, low_open=True)
        object.__setattr__(self, "iterations",
                           check_int_range("ml_iterations", self.iterations, 1, 50))
        check_range("ml_max_step_nm", self.max_step_nm, 0.0, 1e5, low_open=True)
        check_range("ml_initial_sigma_nm", self.initial_sigma_nm, 0.0, 1e5, low_open=True)
        check_range("ml_velocity_gain", self.velocity_gain, 0.0, 1.0)

    @property
    def process_var_nm2(self) -> float:
        """2 D T, the per-axis variance of one scan's Brownian step, nm^2."""
        return 2.0 * self.diffusion_um2_per_s * 1e6 * self.period_s

    @property
    def lead_scans(self) -> float:
        """m + 1: how many scans ahead the command predicts the particle."""
        return float(self.delay_scans + 1)


def _col(value: ArrayLike, batch: int) -> Array:
    return np.broadcast_to(np.asarray(value, dtype=float), (batch,))[:, None]


def expected_and_gradient(delta_nm: ArrayLike, off_x_nm: ArrayLike, off_y_nm: ArrayLike,
                          model: PsfModel) -> tuple[Array, Array]:
    """lambda_i(delta) and d lambda_i / d delta.

    Args:
        delta_nm: particle offset from the scan centre, ``(B, 3)``, nm.
        off_x_nm, off_y_nm: scan point offsets from the centre, ``(B, n)`` or ``(n,)``, nm.
        model: the assumed PSF.

    Returns:
        ``(lam (B, n), grad (B, n, 3))``.
    """
    delta = np.atleast_2d(np.asarray(delta_nm, dtype=float))
    batch = delta.shape[0]
    qx = np.broadcast_to(np.asarray(off_x_nm, dtype=float), (batch, np.shape(off_x_nm)[-1]))
    qy = np.broadcast_to(np.asarray(off_y_nm, dtype=float), qx.shape)
    kt, big_r, g = model.rotation_rad_per_nm, model.lobe_radius_nm, model.peak_counts
    inv_var = 1.0 / model.lobe_sigma_nm**2
    t = -kt * delta[:, 2:3]
    ux, uy = big_r * np.cos(t), big_r * np.sin(t)
    ax, ay = qx - delta[:, 0:1] - ux, qy - delta[:, 1:2] - uy
    bx, by = qx - delta[:, 0:1] + ux, qy - delta[:, 1:2] + uy
    ea = np.exp(-0.5 * inv_var * (ax * ax + ay * ay))
    eb = np.exp(-0.5 * inv_var * (bx * bx + by * by))
    lam = g * (ea + eb) + model.background_counts
    gi = g * inv_var
    grad = np.empty(lam.shape + (3,))
    grad[..., 0] = gi * (ea * ax + eb * bx)
    grad[..., 1] = gi * (ea * ay + eb * by)
    # d/dt of the lobe centres: +/- (-uy, ux); dt/dz = -k_theta.
    a_dot = -ax * uy + ay * ux
    b_dot = -bx * uy + by * ux
    grad[..., 2] = -kt * gi * (ea * a_dot - eb * b_dot)
    return lam, grad


def fisher_information(delta_nm: ArrayLike, off_x_nm: ArrayLike, off_y_nm: ArrayLike,
                       model: PsfModel) -> Array:
    """Expected Fisher information of one scan about delta, ``(B, 3, 3)``, nm^-2."""
    lam, grad = expected_and_gradient(delta_nm, off_x_nm, off_y_nm, model)
    return np.einsum("bni,bnj->bij", grad / lam[..., None], grad)


def map_offset(counts: ArrayLike, off_x_nm: ArrayLike, off_y_nm: ArrayLike, model: PsfModel,
               prior_mean_nm: ArrayLike, prior_cov_nm2: ArrayLike, iterations: int = 3,
               max_step_nm: float = 300.0) -> tuple[Array, Array]:
    """MAP offset of one scan under a Gaussian prior, by Fisher scoring from the prior mean.

    Args:
        counts: ``(B, n)`` photon counts.
        off_x_nm, off_y_nm: scan point offsets, ``(B, n)`` or ``(n,)``, nm.
        prior_mean_nm: ``(B, 3)``; prior_cov_nm2: ``(B, 3, 3)`` (use a huge covariance for
            plain maximum likelihood).

    Returns:
        ``(delta (B, 3), posterior covariance (B, 3, 3))``.
    """
    c = np.atleast_2d(np.asarray(counts, dtype=float))
    mu = np.atleast_2d(np.asarray(prior_mean_nm, dtype=float))
    prec = np.linalg.inv(np.asarray(prior_cov_nm2, dtype=float).reshape(-1, 3, 3))
    delta = mu.copy()
    a_inv = np.linalg.inv(prec)
    for _ in range(int(iterations)):
        lam, grad = expected_and_gradient(delta, off_x_nm, off_y_nm, model)
        w = c / lam - 1.0
        score = np.einsum("bn,bni->bi", w, grad) - np.einsum("bij,bj->bi", prec, delta - mu)
        a = np.einsum("bni,bnj->bij", grad / lam[..., None], grad) + prec
        a_inv = np.linalg.inv(a)
        step = np.einsum("bij,bj->bi", a_inv, score)
        delta = delta + np.clip(step, -max_step_nm, max_step_nm)
    return delta, a_inv


class MlTracker:
    """Batch state of the filter and the command of each scan.

    Call :meth:`command_nm` once per scan, in order, with the scan's centre and counts.
    """

    def __init__(self, batch: int, model: PsfModel, settings: MlSettings) -> None:
        self.model = model
        self.settings = settings
        self.x_hat: Array | None = None                       # particle, stage frame, nm
        self.cov = np.tile(np.eye(3) * settings.initial_sigma_nm**2, (batch, 1, 1))
        self.velocity = np.zeros((batch, 3))                  # nm per scan

    def command_nm(self, centre_nm: ArrayLike, counts: ArrayLike, off_x_nm: ArrayLike,
                   off_y_nm: ArrayLike) -> Array:
        """Update with one scan taken at ``centre_nm`` ``(B, 3)``; the next stage command."""
        centre = np.atleast_2d(np.asarray(centre_nm, dtype=float))
        s = self.settings
        if self.x_hat is None:
            prior_mean = np.zeros_like(centre)
            prior_cov = self.cov
        else:
            prior_mean = self.x_hat + self.velocity - centre
            prior_cov = self.cov + s.process_var_nm2 * np.eye(3)
        delta, cov = map_offset(counts, off_x_nm, off_y_nm, self.model, prior_mean, prior_cov,
                                s.iterations, s.max_step_nm)
        self.velocity = self.velocity + s.velocity_gain * (delta - prior_mean)
        self.x_hat = centre + delta
        self.cov = cov
        return self.x_hat + s.lead_scans * self.velocity


def _scan_step(counts, qx, qy, centre, x_hat, cov, vel, first, g, big_r, inv_var, kt, nb,
               q_var, init_var, v_gain, iterations, max_step, lead, command):
    """One scan of :class:`MlTracker` for one filter, element by element (numba-compiled by
    :class:`SingleScanMl` when numba is installed; plain Python otherwise). Updates
    ``x_hat``, ``cov``, ``vel`` in place and writes the command; the same arithmetic as
    the batch path up to the order of the sums."""
    n = counts.shape[0]
    mu = np.empty(3)
    prec = np.empty((3, 3))
    a = np.empty((3, 3))
    for r in range(3):
        mu[r] = 0.0 if first else x_hat[r] + vel[r] - centre[r]
        for c in range(3):
            prec[r, c] = (init_var if r == c else 0.0) if first else \
                cov[r, c] + (q_var if r == c else 0.0)
    _inv3_py(prec, prec)
    d0, d1, d2 = mu[0], mu[1], mu[2]
    gi = g * inv_var
    for _ in range(iterations):
        t = -kt * d2
        ux = big_r * np.cos(t)
        uy = big_r * np.sin(t)
        s0 = s1 = s2 = 0.0
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        for i in range(n):
            ax = qx[i] - d0 - ux
            ay = qy[i] - d1 - uy
            bx = qx[i] - d0 + ux
            by = qy[i] - d1 + uy
            ea = np.exp(-0.5 * inv_var * (ax * ax + ay * ay))
            eb = np.exp(-0.5 * inv_var * (bx * bx + by * by))
            lam = g * (ea + eb) + nb
            g0 = gi * (ea * ax + eb * bx)
            g1 = gi * (ea * ay + eb * by)
            g2 = -kt * gi * (ea * (-ax * uy + ay * ux) - eb * (-bx * uy + by * ux))
            w = counts[i] / lam - 1.0
            s0 += w * g0
            s1 += w * g1
            s2 += w * g2
            il = 1.0 / lam
            a00 += g0 * g0 * il
            a01 += g0 * g1 * il
            a02 += g0 * g2 * il
            a11 += g1 * g1 * il
            a12 += g1 * g2 * il
            a22 += g2 * g2 * il
        r0, r1, r2 = d0 - mu[0], d1 - mu[1], d2 - mu[2]
        s0 -= prec[0, 0] * r0 + prec[0, 1] * r1 + prec[0, 2] * r2
        s1 -= prec[1, 0] * r0 + prec[1, 1] * r1 + prec[1, 2] * r2
        s2 -= prec[2, 0] * r0 + prec[2, 1] * r1 + prec[2, 2] * r2
        a[0, 0] = a00 + prec[0, 0]
        a[0, 1] = a01 + prec[0, 1]
        a[0, 2] = a02 + prec[0, 2]
        a[1, 0] = a01 + prec[1, 0]
        a[1, 1] = a11 + prec[1, 1]
        a[1, 2] = a12 + prec[1, 2]
        a[2, 0] = a02 + prec[2, 0]
        a[2, 1] = a12 + prec[2, 1]
        a[2, 2] = a22 + prec[2, 2]
        _inv3_py(a, cov)
        st0 = cov[0, 0] * s0 + cov[0, 1] * s1 + cov[0, 2] * s2
        st1 = cov[1, 0] * s0 + cov[1, 1] * s1 + cov[1, 2] * s2
        st2 = cov[2, 0] * s0 + cov[2, 1] * s1 + cov[2, 2] * s2
        d0 += min(max(st0, -max_step), max_step)
        d1 += min(max(st1, -max_step), max_step)
        d2 += min(max(st2, -max_step), max_step)
    vel[0] += v_gain * (d0 - mu[0])
    vel[1] += v_gain * (d1 - mu[1])
    vel[2] += v_gain * (d2 - mu[2])
    x_hat[0] = centre[0] + d0
    x_hat[1] = centre[1] + d1
    x_hat[2] = centre[2] + d2
    for r in range(3):
        command[r] = x_hat[r] + lead * vel[r]


def inverse3_into(m, out):
    """Inverse of a 3x3 matrix by the adjugate into ``out`` (``out`` may be ``m``).

    Plain element arithmetic, so numba compiles it as it is: the node's one-scan path and
    the fused evaluator's ML rows (dh_tracker_tuning.core.kernels) both use this one."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    c10 = m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]
    c11 = m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]
    c12 = m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]
    c20 = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    c21 = m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]
    c22 = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    inv_det = 1.0 / (m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02)
    out[0, 0] = c00 * inv_det
    out[0, 1] = c10 * inv_det
    out[0, 2] = c20 * inv_det
    out[1, 0] = c01 * inv_det
    out[1, 1] = c11 * inv_det
    out[1, 2] = c21 * inv_det
    out[2, 0] = c02 * inv_det
    out[2, 1] = c12 * inv_det
    out[2, 2] = c22 * inv_det


#: what _scan_step calls: the plain function, or its numba build once _compiled_step ran
_inv3_py = inverse3_into

_COMPILED: list = []


def _compiled_step():
    """:func:`_scan_step` compiled by numba (imported here, only when asked for), or the
    plain-Python function when numba is missing."""
    if not _COMPILED:
        try:
            import numba
        except ImportError:           # pragma: no cover - numba is in the requirements
            _COMPILED.append(_scan_step)
        else:
            global _inv3_py
            _inv3_py = numba.njit(cache=True)(inverse3_into)
            _COMPILED.append(numba.njit(cache=True)(_scan_step))
    return _COMPILED[0]


class SingleScanMl:
    """The node's per-scan ML tracker: one filter, one compiled call per scan.

    ``reset()`` on a new episode (scan_index 0). ``compiled=False`` runs the same
    element-by-element arithmetic in Python (tests).
    """

    def __init__(self, model: PsfModel, settings: MlSettings, compiled: bool = True) -> None:
        self.model = model
        self.settings = settings
        self._step = _compiled_step() if compiled else _scan_step
        self._key: tuple = ()
        self._command = np.zeros(3)
        self._centre = np.zeros(3)
        m, s = model, settings
        self._args = (m.peak_counts, m.lobe_radius_nm, 1.0 / m.lobe_sigma_nm**2,
                      m.rotation_rad_per_nm, m.background_counts, s.process_var_nm2,
                      s.initial_sigma_nm**2, s.velocity_gain, int(s.iterations),
                      s.max_step_nm, s.lead_scans)
        if compiled:
            self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Run the compiled step once on a dummy scan, so that numba's compilation (or its
        cache load, ~0.4 s) happens here, at start-up, and not on the first scan of an
        episode, where a real-time loop would stall for it. The filter's own state is not
        touched (scratch arrays of the same types)."""
        self._step(np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(3), np.zeros(3),
                   np.zeros((3, 3)), np.zeros(3), True, *self._args, np.zeros(3))

    def reset(self) -> None:
        self.x_hat = np.zeros(3)
        self.cov = np.zeros((3, 3))
        self.velocity = np.zeros(3)
        self._first = True

    def _offsets(self, angles, radius_nm: float) -> None:
        key = (tuple(angles), radius_nm)
        if key != self._key:
            a = np.asarray(key[0], dtype=float)
            self._off_x = radius_nm * np.cos(a)
            self._off_y = radius_nm * np.sin(a)
            self._key = key

    def command_nm(self, centre_nm, counts, angles, radius_nm: float
                   ) -> tuple[list[float], list[float]]:
        """(command, estimated offset x_hat - centre) of one scan, nm."""
        self._offsets(angles, float(radius_nm))
        c = np.asarray(counts, dtype=float)
        centre = self._centre
        centre[0], centre[1], centre[2] = centre_nm
        self._step(c, self._off_x, self._off_y, centre, self.x_hat, self.cov, self.velocity,
                   self._first, *self._args, self._command)
        self._first = False
        return self._command.tolist(), (self.x_hat - centre).tolist()


def crb_nm(off_x_nm: ArrayLike, off_y_nm: ArrayLike, model: PsfModel,
           delta_nm: ArrayLike = (0.0, 0.0, 0.0)) -> Array:
    """Cramér-Rao bound of one scan's (x, y, z) at offset delta, std per axis, nm."""
    info = fisher_information(np.asarray(delta_nm, dtype=float)[None, :], off_x_nm, off_y_nm,
                              model)[0]
    return np.sqrt(np.diag(np.linalg.inv(info)))


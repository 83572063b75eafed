"""Batch closed-loop evaluator: P parameter vectors x E episodes in one vectorised loop.

The tuner (Sec. III, Algorithm 1) scores a whole swarm of parameter vectors

    Theta = [G, R, n_CirclePts, r_scan, k_3]

on the same training episodes. :func:`evaluate_batch` runs all ``P * E`` closed loops at
once, each row with its own parameters, and gives for every row exactly the metrics that
:func:`~dh_tracker_tuning.core.episode.run_episodes` gives for that row's configuration and
seed (the tests compare them bit for bit).

Mapping of the paper's Theta to the configuration (``geometry_reading``):

* ``"swapped"`` (default, the project's reading, docs/paper_study.md): the paper's ``R`` is
  the scan circle radius (``ScanConfig.scan_radius_nm``) and the paper's ``r_scan`` is the
  lobe distance (``PsfConfig.lobe_radius_nm``). With it the paper's printed optimum
  (R = 1200, r_scan = 971.9) is the project's default configuration, which tracks.
* ``"literal"``: ``R`` is the lobe distance and ``r_scan`` the scan radius, as eqs. (3)
  and the scan definition print them.

``G`` is ``PsfConfig.peak_counts``, ``n_CirclePts`` is ``ScanConfig.n_points`` and ``k_3``
is ``ControllerConfig.k3_nm_per_rad``; everything else comes from the base configuration.

How one scan k runs for the live rows (the rows not yet lost):

1. The scan offsets ``r_scan (cos phi_i, sin phi_i)`` of each row are computed once; rows
   with fewer points than ``n_max`` are padded, the padded points get a zero rate (so zero
   counts) and are excluded from the half sums and the peak search.
2. The photon uniforms depend only on (seed, step, point), so they are drawn once per
   episode and shared by the P rows of that episode.
3. Expected counts come from :func:`masked_scan_rates` (the arithmetic of
   :func:`~dh_tracker_sim.core.physics.dh_intensity`, without its 4-D temporaries), the
   counts from the inverse-transform Poisson sampler (:func:`poisson_inverse_fast`: the
   recursion of :func:`~dh_tracker_sim.core.physics.poisson_inverse` on the undecided
   elements only, in numpy or, when installed, numba), the error signals from
   :func:`masked_estimate` (the arithmetic of
   :func:`~dh_tracker_control.core.tracker.estimate`, with per-row tables), the command
   from eq. (8) with per-row gains, the stage from
   :func:`~dh_tracker_sim.core.physics.stage_step_nm` and the metrics from
   :class:`~dh_tracker_sim.core.metrics.MetricsAccumulator`.
4. Rows that became lost are dropped from the live set; the loop ends when none is live.

That is the numpy loop (``backend="numpy"`` or ``"numba"``, the latter with the compiled
Poisson sampler). ``backend="fused"`` (the default ``"auto"`` when numba is installed)
runs the same steps for each row in one compiled kernel,
:func:`~dh_tracker_tuning.core.kernels.run_rows`: every row's whole closed loop over its
scans, stopped at its loss, rows spread over threads (``threads=``), from the same
precomputed tables (offsets, half-sum signs, peak tables) as the numpy loop. It gives the
same metrics and the same work accounting (``scans_run``, ``scan_steps``,
``photon_samples``); the kernels module states the one (~1e-16 per photon sample) way its
C-library exp could differ.

Each re-implemented piece is tested equal, bit for bit, to the core function it replaces.
The only possible difference from ``run_episodes`` is the Poisson sampler's iteration cap
(see :func:`poisson_inverse_compact`), reached with probability ~1e-16 per draw.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_control.core.tracker import Estimate, loop_gains_of
from dh_tracker_sim.core.metrics import EpisodeMetrics, MetricsAccumulator
from dh_tracker_sim.core.physics import stage_step_nm
from dh_tracker_sim.core.rng import Stream, uniform

from .episode import EpisodeConfig, episode_trajectories_nm, n_scans

__all__ = [
    "BACKENDS",
    "GEOMETRY_READINGS",
    "HAVE_NUMBA",
    "THETA_NAMES",
    "BatchEvaluation",
    "GeometryReading",
    "ScanTables",
    "config_to_theta",
    "evaluate_batch",
    "masked_estimate",
    "masked_scan_rates",
    "poisson_inverse_compact",
    "poisson_inverse_fast",
    "scan_tables",
    "theta_to_config",
]

Array = NDArray[np.float64]
GeometryReading = Literal["swapped", "literal"]

#: Names of the columns of Theta, in the paper's order.
THETA_NAMES: tuple[str, ...] = ("G", "R_nm", "n_points", "r_scan_nm", "k3_nm_per_rad")
#: Accepted values of ``geometry_reading``.
GEOMETRY_READINGS: tuple[str, ...] = ("swapped", "literal")

_N_THETA = len(THETA_NAMES)


def _check_reading(geometry_reading: str) -> None:
    if geometry_reading not in GEOMETRY_READINGS:
        raise ValueError(f"geometry_reading = {geometry_reading!r} is invalid; expected one of "
                         f"{GEOMETRY_READINGS}")


def theta_to_config(
    theta: ArrayLike, base: EpisodeConfig, geometry_reading: GeometryReading = "swapped"
) -> EpisodeConfig:
    """The episode configuration of one parameter vector.

    Args:
        theta: ``[G (counts), R (nm), n_points, r_scan (nm), k3 (nm/rad)]``, shape ``(5,)``;
            ``n_points`` must be integral.
        base: configuration supplying every other value.
        geometry_reading: ``"swapped"`` (paper's R = scan radius, r_scan = lobe distance) or
            ``"literal"`` (R = lobe distance, r_scan = scan radius).

    Returns:
        ``base`` with the five values replaced (validated by the config dataclasses).

    Raises:
        ValueError: wrong shape or reading; ConfigError (a ValueError) for out-of-range values.
    """
    _check_reading(geometry_reading)
    row = np.asarray(theta, dtype=float)
    if row.shape != (_N_THETA,):
        raise ValueError(f"theta has shape {row.shape}; expected ({_N_THETA},) ordered as "
                         f"{THETA_NAMES}")
    g, big_r, n, r_scan, k3 = (float(v) for v in row)
    scan_radius, lobe_radius = (big_r, r_scan) if geometry_reading == "swapped" else (r_scan, big_r)
    return dataclasses.replace(
        base,
        psf=dataclasses.replace(base.psf, peak_counts=g, lobe_radius_nm=lobe_radius),
        scan=dataclasses.replace(base.scan, n_points=n, scan_radius_nm=scan_radius),
        controller=dataclasses.replace(base.controller, k3_nm_per_rad=k3),
    )


def config_to_theta(config: EpisodeConfig, geometry_reading: GeometryReading = "swapped") -> Array:
    """Inverse of :func:`theta_to_config`: the Theta of a configuration, shape ``(5,)``."""
    _check_reading(geometry_reading)
    lobe, scan = config.psf.lobe_radius_nm, config.scan.scan_radius_nm
    big_r, r_scan = (scan, lobe) if geometry_reading == "swapped" else (lobe, scan)
    return np.array([config.psf.peak_counts, big_r, config.scan.n_points, r_scan,
                     config.controller.k3_nm_per_rad], dtype=float)


@dataclass(frozen=True)
class ScanTables:
    """Constant per-row tables of padded scans (``n_max`` columns, B rows).

    Attributes:
        angles_rad: phi_i = 2 pi i / n of each row (padded entries continue the formula),
            ``(B, n_max)``, rad.
        mask: True for the row's real scan points, ``(B, n_max)``.
        sign_x, sign_y: half-sum signs of :func:`~dh_tracker_control.core.tracker.estimate`
            (+1, -1, or 0 on the dividing line), 0 on padded points, ``(B, n_max)``.
        table_index: row -> index into the per-n tables, ``(B,)``.
        allowed_by_n: ``[t, i, j]``: real point j may be the second peak when point i is
            the first, for the t-th distinct n, ``(U, n_max, n_max)``.
        theta_by_n: ``[t, i, j]``: direction of the line through points i and j wrapped to
            [-pi/2, pi/2), ``(U, n_max, n_max)``, rad.
    """

    angles_rad: Array
    mask: NDArray[np.bool_]
    sign_x: Array
    sign_y: Array
    table_index: NDArray[np.intp]
    allowed_by_n: NDArray[np.bool_]
    theta_by_n: Array


def _angles_padded(n_points: NDArray[np.int64], n_max: int) -> Array:
    """phi_i = 2 pi i / n per row with the arithmetic of ``scan_angles_rad``, ``(B, n_max)``."""
    return 2.0 * np.pi * np.arange(n_max) / n_points[:, None]


def scan_tables(n_points: ArrayLike, min_peak_separation_rad: float) -> ScanTables:
    """Precompute the constant tables of padded scans.

    Every value is formed by the numpy expression :func:`~dh_tracker_control.core.tracker.
    estimate` evaluates on each call, on the same operands, so it is the same bit for bit.

    Args:
        n_points: points per scan of each row, integers >= 3, shape ``(B,)``.
        min_peak_separation_rad: minimum angular distance between the two peaks, rad.
    """
    n_row = np.asarray(n_points, dtype=np.int64).reshape(-1)
    n_max = int(n_row.max())
    angles = _angles_padded(n_row, n_max)
    mask = np.arange(n_max) < n_row[:, None]
    cos, sin = np.cos(angles), np.sin(angles)
    tol = 1e-9
    sign_x = np.where(mask & (np.abs(cos) >= tol), np.sign(cos), 0.0)
    sign_y = np.where(mask & (np.abs(sin) >= tol), np.sign(sin), 0.0)
    distinct, table_index = np.unique(n_row, return_inverse=True)
    u_angles = _angles_padded(distinct, n_max)                     # (U, n_max)
    u_mask = np.arange(n_max) < distinct[:, None]
    a1 = u_angles[:, :, None]                                      # first peak i
    a2 = u_angles[:, None, :]                                      # candidate j
    gap = np.abs(np.mod(a2 - a1 + np.pi, 2.0 * np.pi) - np.pi)   # circular distance
    allowed = (gap >= min_peak_separation_rad - 1e-12) & u_mask[:, None, :]
    direction = np.arctan2(np.sin(a2) - np.sin(a1), np.cos(a2) - np.cos(a1))
    theta = np.mod(direction + np.pi / 2, np.pi) - np.pi / 2
    return ScanTables(angles, mask, sign_x, sign_y,
                      table_index.reshape(-1).astype(np.intp), allowed, theta)


def _estimate_rows(counts: NDArray[np.int64], mask: NDArray[np.bool_], sign_x: Array,
                   sign_y: Array, table_index: NDArray[np.intp], tables: ScanTables) -> Estimate:
    n_cols = counts.shape[-1]
    # Sums of integers times +1, -1 or 0 are exact in float64 in any order.
    e_x = np.einsum("ij,ij->i", sign_x, counts.astype(float))
    e_y = np.einsum("ij,ij->i", sign_y, counts.astype(float))
    peak_counts = np.where(mask, counts, -1)
    total = np.sum(np.maximum(peak_counts, 0), axis=-1)
    first = np.argmax(peak_counts, axis=-1)
    allowed = tables.allowed_by_n[table_index, first, :n_cols]
    second = np.argmax(np.where(allowed, peak_counts, -1), axis=-1)
    theta_hat = tables.theta_by_n[table_index, first, second]
    theta_hat = np.where(total > 0, theta_hat, 0.0)
    return Estimate(e_x, e_y, theta_hat, total)


def masked_estimate(counts: ArrayLike, tables: ScanTables,
                    rows: ArrayLike | None = None) -> Estimate:
    """:func:`~dh_tracker_control.core.tracker.estimate` for padded scans.

    Padded points (``tables.mask`` False) count for neither half, not in the total and are
    never a peak. For unpadded rows the result equals ``estimate(counts, angles, min_sep)``
    bit for bit; for padded rows it equals ``estimate`` of the row's real points.

    Args:
        counts: photon counts (non-negative), shape ``(b, m)`` with m <= n_max; columns
            beyond the row's n are ignored.
        tables: from :func:`scan_tables`, for all B rows.
        rows: which of the B table rows the b count rows are, shape ``(b,)`` (all if None).

    Returns:
        :class:`~dh_tracker_control.core.tracker.Estimate`, arrays of shape ``(b,)``.
    """
    counts = np.asarray(counts, dtype=np.int64)
    rows = np.arange(counts.shape[0]) if rows is None else np.asarray(rows, dtype=np.intp)
    m = counts.shape[-1]
    return _estimate_rows(counts, tables.mask[rows, :m], tables.sign_x[rows, :m],
                          tables.sign_y[rows, :m], tables.table_index[rows], tables)


def masked_scan_rates(
    centre_nm: Array, offset_x_nm: Array, offset_y_nm: Array, mask: NDArray[np.bool_],
    particle_nm: Array, peak_counts: Array, lobe_radius_nm: Array, lobe_sigma_nm: float,
    rotation_rad_per_nm: float, background_counts: float,
) -> Array:
    """Expected counts I + N_B at padded scan points; 0 at padded points.

    The arithmetic of :func:`~dh_tracker_sim.core.instrument.expected_scan_counts`
    (eqs. 2-4 via :func:`~dh_tracker_sim.core.physics.dh_intensity`), operation for
    operation, without the intermediate ``(b, 2, n, 2)`` arrays.

    Args:
        centre_nm: scan centre (x, y) and focal plane z of each row, ``(b, 3)``, nm.
        offset_x_nm, offset_y_nm: r_scan cos(phi_i), r_scan sin(phi_i), ``(b, m)``, nm.
        mask: real points, ``(b, m)``.
        particle_nm: particle position, ``(b, 3)``, nm.
        peak_counts: G per row, ``(b,)``, counts.
        lobe_radius_nm: lobe distance per row, ``(b,)``, nm.
        lobe_sigma_nm, rotation_rad_per_nm, background_counts: shared PSF values.

    Returns:
        rates, ``(b, m)``, counts.
    """
    theta = -np.asarray(rotation_rad_per_nm, dtype=float) * (particle_nm[:, 2] - centre_nm[:, 2])
    lobe_dx = lobe_radius_nm * np.cos(theta)
    lobe_dy = lobe_radius_nm * np.sin(theta)
    px = centre_nm[:, 0:1] + offset_x_nm
    py = centre_nm[:, 1:2] + offset_y_nm
    d2 = np.empty((2,) + px.shape)
    for lobe, sign in ((0, 1.0), (1, -1.0)):
        if sign > 0:
            lx, ly = particle_nm[:, 0] + lobe_dx, particle_nm[:, 1] + lobe_dy
        else:
            lx, ly = particle_nm[:, 0] - lobe_dx, particle_nm[:, 1] - lobe_dy
        dx = px - lx[:, None]
        dy = py - ly[:, None]
        np.multiply(dx, dx, out=dx)
        np.multiply(dy, dy, out=dy)
        np.add(dx, dy, out=d2[lobe])
    inv_two_var = 1.0 / (2.0 * np.asarray(lobe_sigma_nm, dtype=float) ** 2)
    np.negative(d2, out=d2)
    np.multiply(d2, inv_two_var, out=d2)
    np.exp(d2, out=d2)
    signal = peak_counts[:, None] * (d2[0] + d2[1])
    return np.where(mask, signal + background_counts, 0.0)


def _poisson_limit(lam: Array) -> int:
    """The reference's cap on the number of CDF terms, from the largest rate."""
    peak = float(np.max(lam, initial=0.0))
    return int(peak + 12.0 * np.sqrt(peak) + 20.0)


def poisson_inverse_compact(rate: ArrayLike, u: ArrayLike) -> NDArray[np.int64]:
    """Poisson(rate) by inverse transform, iterating on the undecided elements only.

    The arithmetic of :func:`~dh_tracker_sim.core.physics.poisson_inverse`: p_0 =
    exp(-rate), p_j = p_{j-1} * (rate / j), cdf_j = cdf_{j-1} + p_j summed in order, and
    k = the first j with u <= cdf_j, at most the cap L = int(peak + 12 sqrt(peak) + 20) of
    the largest rate passed. Every element gets the reference's value bit for bit; the
    arrays are compacted whenever fewer than half of their elements are undecided, so the
    work is about sum(k + 1) instead of size * max(k).

    The one case where a sampler's result depends on the batch is the cap: it is reached
    only when rounding keeps the CDF below u (u within ~1e-16 of 1, probability ~1e-16 per
    draw), and then k = L depends on the largest rate of the array passed, here as in the
    reference, whose batches differ from the evaluator's.

    Args:
        rate: Poisson means, any shape, each below ~700.
        u: uniforms in (0, 1), broadcastable to ``rate``.

    Returns:
        counts, the broadcast shape.
    """
    lam, u = np.broadcast_arrays(np.asarray(rate, dtype=float), np.asarray(u, dtype=float))
    shape = lam.shape
    lam = lam.reshape(-1)
    u = u.reshape(-1)
    p = np.exp(-lam)
    k = np.zeros(lam.size, dtype=np.int64)
    idx = np.flatnonzero(u > p)
    lam_a, u_a, p_a = lam[idx], u[idx], p[idx]
    cdf_a = p_a.copy()
    k_a = np.zeros(idx.size, dtype=np.int64)
    limit = _poisson_limit(lam)
    j = 0
    active = idx.size
    # Decided elements keep iterating harmlessly (cdf only grows, so they stay decided);
    # k_a counts the iterations after which an element was still undecided, so an element
    # decided at iteration j has k_a = j - 1 and k = j.
    while active and j < limit:
        j += 1
        p_a = p_a * (lam_a / j)
        cdf_a = cdf_a + p_a
        still = u_a > cdf_a
        k_a += still
        active = int(np.count_nonzero(still))
        if active * 2 < still.size:
            done = ~still
            k[idx[done]] = k_a[done] + 1
            idx, lam_a, u_a = idx[still], lam_a[still], u_a[still]
            p_a, cdf_a, k_a = p_a[still], cdf_a[still], k_a[still]
    # Left: elements decided since the last compaction (k_a + 1) and, at the cap, the
    # undecided ones (k_a = L).
    k[idx] = np.minimum(k_a + (u_a <= cdf_a), limit)
    return k.reshape(shape)


#: Whether numba is installed (``backend="numba"`` and ``"fused"``). Found, not imported:
#: importing numba takes ~0.45 s of CPU (floor 16 M photon samples/s), which a process
#: running the numpy backend (a tuning's pool worker, say) need not pay; the backends that
#: need it import it.
HAVE_NUMBA = importlib.util.find_spec("numba") is not None
_NUMBA_KERNEL = None


def _numba_kernel():   # pragma: no cover - compiled lazily, only with numba installed
    global _NUMBA_KERNEL
    if _NUMBA_KERNEL is None:
        import numba

        @numba.njit(cache=False, nogil=True)
        def kernel(lam, p0, u, limit, out):
            for i in range(lam.size):
                rate = lam[i]
                ui = u[i]
                p = p0[i]
                cdf = p
                k = 0
                while ui > cdf and k < limit:
                    k += 1
                    p = p * (rate / k)    # rate / float64(k), as numpy's p * (lam / j)
                    cdf = cdf + p
                out[i] = k
        _NUMBA_KERNEL = kernel
    return _NUMBA_KERNEL


def poisson_inverse_fast(rate: ArrayLike, u: ArrayLike, backend: str = "auto") -> NDArray[np.int64]:
    """Inverse-transform Poisson sampler with a choice of implementation.

    ``"numpy"`` is :func:`poisson_inverse_compact`; ``"numba"`` runs the same recursion per
    element in a compiled loop (no fast-math, so the same IEEE operations in the same order;
    exp(-rate) is still taken by numpy, whose exp differs from libm's in the last bit for
    some arguments). ``"auto"`` is numba when installed. All give the same counts.
    """
    if backend not in ("auto", "numpy", "numba"):
        raise ValueError(f"backend = {backend!r} is invalid; expected 'auto', 'numpy' or 'numba'")
    if backend == "numba" and not HAVE_NUMBA:
        raise ValueError("backend = 'numba' requested but numba is not installed")
    if backend == "numpy" or not HAVE_NUMBA:
        return poisson_inverse_compact(rate, u)
    lam, u = np.broadcast_arrays(np.asarray(rate, dtype=float), np.asarray(u, dtype=float))
    shape = lam.shape
    lam = np.ascontiguousarray(lam).reshape(-1)
    u = np.ascontiguousarray(u).reshape(-1)
    out = np.empty(lam.size, dtype=np.int64)
    _numba_kernel()(lam, np.exp(-lam), u, _poisson_limit(lam), out)
    return out.reshape(shape)


@dataclass(frozen=True)
class BatchEvaluation:
    """Result of :func:`evaluate_batch`.

    ``metrics`` holds flat arrays of shape ``(P * E,)`` (``mae_nm``: ``(P * E, 3)``); row
    ``p * E + e`` is parameter vector p on episode e. :meth:`grid` reshapes a field to
    ``(P, E)`` (``(P, E, 3)``).

    Attributes:
        theta: the parameter vectors, ``(P, 5)``.
        seeds: the episode seeds, ``(E,)``.
        metrics: per-row :class:`~dh_tracker_sim.core.metrics.EpisodeMetrics`.
        scans_run: scans of the loop that were run (to the last loss, or the episode's).
        scan_steps: row-scans simulated (sum over scans of the rows simulated).
        photon_samples: photon counts drawn (sum over simulated row-scans of the row's n).
    """

    theta: Array
    seeds: NDArray[np.uint64]
    metrics: EpisodeMetrics
    scans_run: int
    scan_steps: int
    photon_samples: int

    @property
    def n_params(self) -> int:
        """P, the number of parameter vectors."""
        return int(self.theta.shape[0])

    @property
    def n_episodes(self) -> int:
        """E, the number of episodes."""
        return int(self.seeds.shape[0])

    def grid(self, name: str) -> NDArray:
        """Metric field ``name`` reshaped to ``(P, E)`` (``mae_nm``: ``(P, E, 3)``)."""
        values = getattr(self.metrics, name)
        return values.reshape((self.n_params, self.n_episodes) + values.shape[1:])


def _validate_theta(theta: ArrayLike) -> Array:
    array = np.array(theta, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != _N_THETA or array.shape[0] < 1:
        raise ValueError(f"theta has shape {np.shape(theta)}; expected (P, {_N_THETA}) with "
                         f"columns {THETA_NAMES}")
    if not np.all(np.isfinite(array)):
        p, d = np.argwhere(~np.isfinite(array))[0]
        raise ValueError(f"theta[{p}, {d}] ({THETA_NAMES[d]}) = {float(array[p, d])!r} is not "
                         "finite; expected a finite value")
    n = array[:, 2]
    if not np.all(n == np.round(n)):
        p = int(np.flatnonzero(n != np.round(n))[0])
        raise ValueError(f"theta[{p}, 2] (n_points) = {float(n[p])!r} is not an integer; "
                         "expected an integral value (round it before evaluating)")
    return array


@dataclass(frozen=True)
class _LiveRows:
    """Per-row constants of the rows still simulated, columns cut to their largest n."""

    rows: NDArray[np.intp]        #: indices into the B rows
    episode: NDArray[np.intp]     #: episode of each row
    off_x: Array
    off_y: Array
    mask: NDArray[np.bool_]
    sign_x: Array
    sign_y: Array
    table_index: NDArray[np.intp]
    peak: Array
    lobe_radius: Array
    gains: Array
    n_points: NDArray[np.int64]

    def subset(self, keep: NDArray[np.bool_]) -> _LiveRows:
        n_points = self.n_points[keep]
        m = int(n_points.max()) if n_points.size else 0
        return _LiveRows(
            self.rows[keep], self.episode[keep], self.off_x[keep, :m], self.off_y[keep, :m],
            self.mask[keep, :m], self.sign_x[keep, :m], self.sign_y[keep, :m],
            self.table_index[keep], self.peak[keep], self.lobe_radius[keep], self.gains[keep],
            n_points)


def evaluate_batch(
    theta: ArrayLike,
    base: EpisodeConfig,
    seeds: ArrayLike,
    trajectories_nm: ArrayLike | None = None,
    *,
    geometry_reading: GeometryReading = "swapped",
    stop_on_loss: bool = True,
    drop_lost: bool = True,
    backend: str = "auto",
    threads: int | None = None,
) -> BatchEvaluation:
    """Run every parameter vector on every episode, all ``P * E`` closed loops at once.

    Args:
        theta: parameter vectors, shape ``(P, 5)`` (or ``(5,)``), columns
            ``[G (counts), R (nm), n_points (integral), r_scan (nm), k3 (nm/rad)]``.
        base: every other setting (sigma_DH, k_theta, N_B, rate, motion, stage, k1, k2,
            signs, gamma, duration).
        seeds: episode seeds, shape ``(E,)``: the photon stream and, without
            ``trajectories_nm``, the Brownian trajectory (shared by the P rows).
        trajectories_nm: particle positions, shape ``(E, K', 3)`` with K' >= the episode's
            scans, nm; replaces the seeds' own trajectories (the tuner caches them).
        geometry_reading: how Theta's R and r_scan map to the scan and lobe radii:
            ``"swapped"`` (default) or ``"literal"`` (module docstring).
        stop_on_loss: end once every row is lost (as ``run_episodes``).
        drop_lost: stop simulating rows once they are lost (their metrics are final then;
            the metrics are the same either way).
        backend: ``"fused"``: every row's whole closed loop in one compiled numba kernel
            (:mod:`~dh_tracker_tuning.core.kernels`, threaded over rows, each row stopped
            at its loss); ``"numpy"`` / ``"numba"``: the vectorised numpy loop over scans
            with the numpy or numba Poisson sampler (:func:`poisson_inverse_fast`);
            ``"auto"``: ``"fused"`` when numba is installed, else ``"numpy"``. All give
            the same metrics (the kernels module states the one, ~1e-16 per photon,
            exception).
        threads: threads of the fused kernel for this call, 1 to
            ``NUMBA_NUM_THREADS`` (None: numba's current setting, ``numba.get_num_threads()``;
            a process pool runs one per process). Ignored by the numpy loop.

    Returns:
        :class:`BatchEvaluation` with per-row metrics, row ``p * E + e``.

    Raises:
        ValueError: bad shapes, non-finite or non-integral values, an unknown reading or
            backend, or an out-of-range parameter
            (:class:`~dh_tracker_common.core.validation.ConfigError`, naming it).
    """
    theta = _validate_theta(theta)
    configs = [theta_to_config(row, base, geometry_reading) for row in theta]   # validates
    seeds = np.atleast_1d(np.asarray(seeds))
    if seeds.ndim != 1 or seeds.size == 0:
        raise ValueError(f"seeds has shape {seeds.shape}; expected (E,) with E >= 1")
    seeds = seeds.astype(np.uint64)
    backend = _resolve_backend(backend)    # checks it early; "auto" -> fused or numpy
    fused = backend == "fused"
    if fused:
        threads = _check_threads(threads)
    n_par, n_ep = theta.shape[0], seeds.size
    steps = n_scans(base)
    period = base.scan.period_s
    particle = episode_trajectories_nm(base, seeds, trajectories_nm)

    # Row b = p * E + e.
    n_rows = n_par * n_ep
    par_of_row = np.repeat(np.arange(n_par), n_ep)
    ep_of_row = np.tile(np.arange(n_ep), n_par)
    n_row = np.array([c.scan.n_points for c in configs], dtype=np.int64)[par_of_row]
    n_max = int(n_row.max())
    tables = scan_tables(n_row, base.controller.min_peak_separation_rad)
    scan_radius = np.array([c.scan.scan_radius_nm for c in configs])[par_of_row]
    # r cos(phi) as scan_points_nm forms it: radius[..., None] * np.cos(angles).
    live = _LiveRows(
        rows=np.arange(n_rows), episode=ep_of_row,
        off_x=scan_radius[:, None] * np.cos(tables.angles_rad),
        off_y=scan_radius[:, None] * np.sin(tables.angles_rad),
        mask=tables.mask, sign_x=tables.sign_x, sign_y=tables.sign_y,
        table_index=tables.table_index,
        peak=np.array([c.psf.peak_counts for c in configs])[par_of_row],
        lobe_radius=np.array([c.psf.lobe_radius_nm for c in configs])[par_of_row],
        gains=np.stack([c.controller.gains for c in configs])[par_of_row],
        n_points=n_row)
    psf = base.psf
    lag_xy, lag_z = base.stage.lag_factors(period)
    if fused:
        return _evaluate_fused(theta, base, seeds, particle, live, tables, steps, lag_xy,
                               lag_z, stop_on_loss, drop_lost, threads)
    if base.controller.estimator != "halves" or base.delay_scans or base.delay_compensation:
        # (the vectorised loop has neither the ML filter nor a loop delay)
        return _evaluate_rows_reference(theta, configs, seeds, particle, stop_on_loss)
    index = np.arange(n_max, dtype=np.uint64)
    seed_col = seeds[:, None]

    acc = MetricsAccumulator(n_rows, base.gamma_nm)
    stage = particle[ep_of_row, 0] * 0.0     # the stage starts at the origin, as run_episodes
    error_full = np.zeros((n_rows, 3))
    total_full = np.zeros(n_rows, dtype=np.int64)
    scan_steps = photon_samples = scans_run = 0
    for k in range(steps):
        m = live.off_x.shape[1]
        x_p = particle[live.episode, k]
        rate = masked_scan_rates(stage, live.off_x, live.off_y, live.mask, x_p, live.peak,
                                 live.lobe_radius, psf.lobe_sigma_nm, psf.rotation_rad_per_nm,
                                 psf.background_counts)
        # The photon uniforms depend on (seed, step, point) only: drawn once per episode.
        u = uniform(seed_col, Stream.PHOTONS, k, index[:m])[live.episode]
        counts = poisson_inverse_fast(rate, u, backend)
        est = _estimate_rows(counts, live.mask, live.sign_x, live.sign_y, live.table_index,
                             tables)
        # Eq. (8) with per-row gains, as next_command_nm: centre + gains * signals.
        command = stage + live.gains * np.stack([est.e_x, est.e_y, est.theta_hat], axis=-1)
        error_full[live.rows] = stage - x_p
        total_full[live.rows] = est.total
        alive = acc.add(error_full, total_full)
        scans_run = k + 1
        scan_steps += live.rows.size
        photon_samples += int(live.n_points.sum())
        if stop_on_loss and not alive.any():
            break
        if drop_lost and not alive.any():
            break      # nothing left to simulate; the metrics are final
        stage = stage_step_nm(stage, command, lag_xy, lag_z,
                              base.stage.travel_xy_nm, base.stage.travel_z_nm)
        if drop_lost:
            keep = alive[live.rows]
            if not keep.all():
                live = live.subset(keep)
                stage = stage[keep]
    metrics = acc.result(period, n_row, psf.background_counts)
    return BatchEvaluation(theta=theta, seeds=seeds, metrics=metrics, scans_run=scans_run,
                           scan_steps=scan_steps, photon_samples=photon_samples)


BACKENDS: tuple[str, ...] = ("auto", "fused", "numpy", "numba")


def _resolve_backend(backend: str) -> str:
    """The backend evaluate_batch runs: checks the name, resolves ``"auto"``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r} is invalid; expected one of {BACKENDS}")
    if backend in ("fused", "numba") and not HAVE_NUMBA:
        raise ValueError(f"backend = {backend!r} requested but numba is not installed")
    if backend == "auto":
        return "fused" if HAVE_NUMBA else "numpy"
    return backend


def _check_threads(threads: int | None) -> int | None:
    if threads is None:
        return None
    from . import kernels
    most = kernels.max_threads()
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) \
            or not 1 <= threads <= most:
        raise ValueError(f"threads = {threads!r} is invalid; expected an integer in "
                         f"[1, {most}] (NUMBA_NUM_THREADS)")
    return int(threads)


def _ml_params(base: EpisodeConfig) -> NDArray[np.float64] | None:
    """The fused kernel's ML settings (None for the paper's estimator)."""
    ctrl = base.controller
    if ctrl.estimator != "ml":
        return None
    e = base.ml_model_scale
    q = 2.0 * base.motion.diffusion_um2_per_s * e.diffusion * 1e6 * base.scan.period_s
    # The model's factors on G, lobe distance, 1 / (2 sigma^2), k_theta, N_B.
    return np.array([ctrl.ml_iterations, ctrl.ml_max_step_nm, ctrl.ml_initial_sigma_nm**2, q,
                     ctrl.ml_velocity_gain, e.peak, e.lobe_radius, 1.0 / e.sigma**2,
                     e.rotation, e.background, base.delay_scans + 1.0], dtype=float)


def _evaluate_rows_reference(theta: Array, configs: list[EpisodeConfig], seeds,
                             particle: Array, stop_on_loss: bool) -> BatchEvaluation:
    """The numpy path for estimators the vectorised loop lacks: run_episodes per Theta."""
    from .episode import run_episodes

    parts = [run_episodes(c, seeds, trajectories_nm=particle, stop_on_loss=stop_on_loss).metrics
             for c in configs]
    fields = {f.name: np.concatenate([getattr(m, f.name) for m in parts])
              for f in dataclasses.fields(EpisodeMetrics)}
    steps = n_scans(configs[0])
    return BatchEvaluation(theta=theta, seeds=seeds, metrics=EpisodeMetrics(**fields),
                           scans_run=steps, scan_steps=-1, photon_samples=-1)


def _evaluate_fused(theta: Array, base: EpisodeConfig, seeds: NDArray[np.uint64],
                    particle: Array, rows: _LiveRows, tables: ScanTables, steps: int,
                    lag_xy: float, lag_z: float, stop_on_loss: bool, drop_lost: bool,
                    threads: int | None) -> BatchEvaluation:
    """evaluate_batch's loop as one compiled kernel call (the numpy loop's accounting)."""
    from . import kernels

    psf = base.psf

    def run(min_scans: int):
        return kernels.run_rows(
            seeds, particle, rows.episode, rows.n_points, rows.off_x, rows.off_y, rows.sign_x,
            rows.sign_y, rows.table_index, tables.allowed_by_n, tables.theta_by_n, rows.peak,
            rows.lobe_radius, rows.gains, lobe_sigma_nm=psf.lobe_sigma_nm,
            rotation_rad_per_nm=psf.rotation_rad_per_nm,
            background_counts=psf.background_counts, lag_xy=lag_xy, lag_z=lag_z,
            travel_xy_nm=base.stage.travel_xy_nm, travel_z_nm=base.stage.travel_z_nm,
            gamma_nm=base.gamma_nm, steps=steps, min_scans=min_scans, threads=threads,
            ml_params=_ml_params(base), delay_scans=base.delay_scans,
            loop_gains=loop_gains_of(rows.gains) if base.delay_compensation else None)

    if drop_lost:
        # Each row stops at its loss; the numpy loop ends when the last row is lost.
        tracked, alive, sums, scans = run(0)
    elif not stop_on_loss:
        tracked, alive, sums, scans = run(steps)
    else:
        # Lost rows kept until the last loss, as the numpy loop: find it, then rerun.
        scans_run = int(run(0)[3].max())
        tracked, alive, sums, scans = run(scans_run)
    acc = MetricsAccumulator(tracked.size, base.gamma_nm)
    # The accumulator's running sums, accumulated by the kernel in the same order.
    acc.alive = alive
    acc.tracked = tracked
    acc._sum_xy = sums[:, 0].copy()
    acc._sum_xyz = sums[:, 1].copy()
    acc._sum_abs = sums[:, 2:5].copy()
    acc._sum_counts = sums[:, 5].copy()
    metrics = acc.result(base.scan.period_s, rows.n_points, psf.background_counts)
    return BatchEvaluation(theta=theta, seeds=seeds, metrics=metrics,
                           scans_run=int(scans.max()), scan_steps=int(scans.sum()),
                           photon_samples=int(np.dot(scans, rows.n_points)))

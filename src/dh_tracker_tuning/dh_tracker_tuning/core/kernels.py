"""Fused compiled closed loop of the batch evaluator (numba): one kernel for every row.

:func:`run_rows` runs each row (a parameter vector on an episode) through its whole closed
loop in compiled code, with no Python per scan, and stops the row at its loss. Rows are
independent, so blocks of rows are spread over Python threads that each call the same
compiled kernel without the GIL (a guided schedule, so rows lost early do not leave a
thread idle). One kernel per estimator serves one thread and many: a ``prange`` twin,
compiled besides, took 2.4x as long to compile as the serial kernel (34 s against 14 s for
the ML filter's on a 2-core machine), on every machine and change of the core sources, and
numba's OpenMP layer is not fork-safe.

One scan k of a row, operation for operation as the numpy path of
:func:`~dh_tracker_tuning.core.evaluator.evaluate_batch` (and so as
:func:`~dh_tracker_tuning.core.episode.run_episodes` and the node graph):

1. rates I + N_B at the n scan points (:func:`~dh_tracker_sim.core.physics.dh_intensity`:
   theta = -k_theta (z_p - z_s), lobes x_p +/- R (cos, sin) theta, two Gaussians);
2. the photon uniforms of (seed, PHOTONS, k, i): SplitMix64 in uint64 arithmetic as
   :func:`~dh_tracker_sim.core.rng.uniform` (the (seed, stream) prefix hoisted per row);
3. counts by the inverse-CDF recursion of
   :func:`~dh_tracker_tuning.core.evaluator.poisson_inverse_compact`, capped at
   int(peak + 12 sqrt(peak) + 20) of the scan's largest rate (the node graph's cap: its
   instrument draws one scan per call);
4. e_x, e_y, total and the two peaks as
   :func:`~dh_tracker_control.core.tracker.estimate` (theta_hat read from the same
   precomputed per-n table as the numpy path), eq. (8) with the row's gains;
5. the metric sums of :class:`~dh_tracker_sim.core.metrics.MetricsAccumulator`
   (first loss at |x_s - x_p| > gamma, then the row stops accumulating);
6. the stage step of :func:`~dh_tracker_sim.core.physics.stage_step_nm` (clip to the
   travel, then the first-order lag unless all three lags are 1).

Exactness: every operation is the same IEEE operation in the same order as the numpy path
(no fast-math, no contraction into FMAs; integer half sums are exact in any order). The
one source of difference is the elementary functions: numba calls the C library's
exp/sin/cos/hypot, numpy may use its own SIMD versions (on AVX-512 machines numpy's
float64 exp differs from glibc's in the last bit for ~5 % of arguments; sin, cos and hypot
agree). These functions only enter the rates, and a rate one ulp off changes a count only
if the uniform falls within ~1e-16 of a CDF step: ~1e-16 per draw, so every count, every
command, every stage position and therefore every metric is identical bit for bit except
with probability ~1e-16 per photon sample (the tests compare bit for bit).

numba is imported by this module; :mod:`~dh_tracker_tuning.core.evaluator` imports it
only when the fused backend is asked for, so the core works without numba.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from dh_tracker_control.core.ml_tracker import inverse3_into

__all__ = ["SUM_FIELDS", "max_threads", "run_rows"]

#: Columns of the ``sums`` output, the running sums of the metrics accumulator.
SUM_FIELDS = ("xy", "xyz", "abs_x", "abs_y", "abs_z", "counts")

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S12 = np.uint64(12)
_PHOTONS = np.uint64(3)     # rng.Stream.PHOTONS
_TWO_TO_MINUS_52 = 2.0**-52


@numba.njit(cache=True, inline="always")
def _mix(x):
    z = x + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@numba.njit(cache=True, inline="always")
def _scan_counts(b, n, k, seed_prefix, sx, sy, sz, xpx, xpy, xpz, off_x, off_y, g_peak,
                 radius, neg_rot, inv_two_var, background, rate, counts):
    """Scan k of row b: the rates at its n points (dh_intensity + background, in
    masked_scan_rates' order of operations) into ``rate``, the counts (uniforms of
    (seed, PHOTONS, k, i), inverse CDF) into ``counts``; returns the total count."""
    theta = neg_rot * (xpz - sz)
    ldx = radius * np.cos(theta)
    ldy = radius * np.sin(theta)
    l0x = xpx + ldx
    l0y = xpy + ldy
    l1x = xpx - ldx
    l1y = xpy - ldy
    peak_rate = 0.0
    for i in range(n):
        px = sx + off_x[b, i]
        py = sy + off_y[b, i]
        dx = px - l0x
        dy = py - l0y
        d0 = dx * dx + dy * dy
        dx = px - l1x
        dy = py - l1y
        d1 = dx * dx + dy * dy
        r = g_peak * (np.exp((-d0) * inv_two_var) + np.exp((-d1) * inv_two_var)) \
            + background
        rate[i] = r
        if r > peak_rate:
            peak_rate = r
    limit = int(peak_rate + 12.0 * np.sqrt(peak_rate) + 20.0)
    prefix = _mix(seed_prefix ^ np.uint64(k))
    total = 0
    for i in range(n):
        h = _mix(prefix ^ np.uint64(i))
        u = (np.float64(h >> _S12) + 0.5) * _TWO_TO_MINUS_52
        lam = rate[i]
        p = np.exp(-lam)
        cdf = p
        c = 0
        while u > cdf and c < limit:
            c += 1
            p = p * (lam / c)
            cdf = cdf + p
        counts[i] = c
        total += c
    return total


@numba.njit(cache=True, inline="always")
def _account(acc, alive, ex, ey, ez, total, gamma):
    """The metrics of one scan with error (ex, ey, ez) nm: lost once the 3D error exceeds
    gamma; while alive, its errors and counts are added to ``acc`` (SUM_FIELDS order).
    Returns whether the row is still alive."""
    xy = np.hypot(ex, ey)
    xyz = np.sqrt(xy * xy + ez * ez)
    if alive and not xyz <= gamma:
        alive = False
    if alive:
        acc[0] += xy
        acc[1] += xyz
        acc[2] += abs(ex)
        acc[3] += abs(ey)
        acc[4] += abs(ez)
        acc[5] += np.float64(total)
    return alive


@numba.njit(cache=True, inline="always")
def _stage_step(sx, sy, sz, cx, cy, cz, travel_xy, travel_z, ideal, lag_xy, lag_z):
    """The stage after command (cx, cy, cz): clipped to the travel, then the first-order
    lag (stage_step_nm); returns the new (sx, sy, sz)."""
    tx = min(max(cx, -travel_xy), travel_xy)
    ty = min(max(cy, -travel_xy), travel_xy)
    tz = min(max(cz, -travel_z), travel_z)
    if ideal:
        return tx, ty, tz
    return sx + lag_xy * (tx - sx), sy + lag_xy * (ty - sy), sz + lag_z * (tz - sz)


@numba.njit(cache=True, inline="always")
def _delay_ring_start(hist, delay, sx, sy, sz):
    """The delay ring at an episode's start: the stage (sx, sy, sz) as the position of scan
    0; returns the ring's length (delay + 1) and the stage's newest commanded position."""
    hist[0, 0] = sx
    hist[0, 1] = sy
    hist[0, 2] = sz
    return delay + 1, sx, sy, sz

@numba.njit(cache=True, inline="always")
def _delayed_stage_step(hist, ring, delay, k, lx, ly, lz, cx, cy, cz, travel_xy, travel_z,
                        ideal, lag_xy, lag_z):
    """The stage with a loop delay of `delay` scans: (lx, ly, lz), where the commands so far
    have put it, steps on to command (cx, cy, cz) and is kept in the ring `hist` (rows
    indexed modulo `ring`); scan k + 1 is measured at the position `delay` scans older
    (never before scan 1's). Returns the new (lx, ly, lz) and that measured position."""
    lx, ly, lz = _stage_step(lx, ly, lz, cx, cy, cz, travel_xy, travel_z, ideal, lag_xy, lag_z)
    j = k + 1
    hist[j % ring, 0] = lx
    hist[j % ring, 1] = ly
    hist[j % ring, 2] = lz
    src = max(1, j - delay) % ring
    return lx, ly, lz, hist[src, 0], hist[src, 1], hist[src, 2]


@numba.njit(cache=True, nogil=True)
def _run_row(b, seeds, particle, row_episode, n_row, off_x, off_y, sign_x, sign_y,
             table_index, allowed, theta_tab, peak, lobe, gains, inv_two_var, rotation,
             background, lag_xy, lag_z, ideal, travel_xy, travel_z, gamma, steps,
             min_scans, tracked_out, alive_out, sums_out, scans_out, rate, counts, delay,
             loop_gains, compensate, hist):
    e = row_episode[b]
    n = n_row[b]
    t = table_index[b]
    g_peak = peak[b]
    radius = lobe[b]
    k1 = gains[b, 0]
    k2 = gains[b, 1]
    k3 = gains[b, 2]
    a1 = loop_gains[b, 0]
    a2 = loop_gains[b, 1]
    a3 = loop_gains[b, 2]
    neg_rot = -rotation
    seed_prefix = _mix(_mix(np.uint64(seeds[e])) ^ _PHOTONS)
    # The stage starts at the origin as particle[:, 0] * 0.0 (keeping the zero's sign).
    sx = particle[e, 0, 0] * 0.0
    sy = particle[e, 0, 1] * 0.0
    sz = particle[e, 0, 2] * 0.0
    ux = sx                    # the compensated law's last command: the first stage
    uy = sy
    uz = sz
    # A loop delay of m scans: scan j is measured at the stage commanded from scan
    # max(0, j - 1 - m) (hist: the last m + 1 commanded positions, a ring); (lx, ly, lz):
    # the stage's newest commanded position, which it steps from.
    ring, lx, ly, lz = _delay_ring_start(hist, delay, sx, sy, sz)
    alive = True
    tracked = 0
    acc = np.zeros(6)          # SUM_FIELDS of this row (a local: no false sharing)
    scans = 0
    for k in range(steps):
        xpx = particle[e, k, 0]
        xpy = particle[e, k, 1]
        xpz = particle[e, k, 2]
        total = _scan_counts(b, n, k, seed_prefix, sx, sy, sz, xpx, xpy, xpz, off_x, off_y,
                             g_peak, radius, neg_rot, inv_two_var, background, rate, counts)
        # The half sums and the peak point, over the counts in point order.
        e_x = 0.0
        e_y = 0.0
        first = 0
        best = -1
        for i in range(n):
            c = counts[i]
            fc = np.float64(c)
            e_x += sign_x[b, i] * fc
            e_y += sign_y[b, i] * fc
            if c > best:
                best = c
                first = i
        # Second peak: the highest count at least the minimum separation from the first.
        second = 0
        best2 = counts[0] if allowed[t, first, 0] else -1
        for j in range(1, n):
            v = counts[j] if allowed[t, first, j] else -1
            if v > best2:
                best2 = v
                second = j
        theta_hat = theta_tab[t, first, second] if total > 0 else 0.0
        # Eq. (8) from the scan centre (or the delay-compensated command from the last
        # command, compensated_command_nm), then the metrics of this scan.
        if compensate:
            cx = (1.0 - a1) * ux + a1 * sx + k1 * e_x
            cy = (1.0 - a2) * uy + a2 * sy + k2 * e_y
            cz = (1.0 - a3) * uz + a3 * sz + k3 * theta_hat
            ux = cx
            uy = cy
            uz = cz
        else:
            cx = sx + k1 * e_x
            cy = sy + k2 * e_y
            cz = sz + k3 * theta_hat
        alive = _account(acc, alive, sx - xpx, sy - xpy, sz - xpz, total, gamma)
        scans = k + 1
        if alive:
            tracked += 1
        elif scans >= min_scans:
            break
        if delay == 0:
            sx, sy, sz = _stage_step(sx, sy, sz, cx, cy, cz, travel_xy, travel_z, ideal,
                                     lag_xy, lag_z)
        else:
            lx, ly, lz, sx, sy, sz = _delayed_stage_step(
                hist, ring, delay, k, lx, ly, lz, cx, cy, cz, travel_xy, travel_z, ideal,
                lag_xy, lag_z)
    tracked_out[b] = tracked
    alive_out[b] = alive
    sums_out[b, :] = acc
    scans_out[b] = scans


#: 3x3 inverse by the adjugate, the ML tracker's own (one copy for node and evaluator)
_inv3 = numba.njit(cache=True, inline="always")(inverse3_into)


@numba.njit(cache=True, nogil=True)
def _run_row_ml(b, seeds, particle, row_episode, n_row, off_x, off_y, sign_x, sign_y,
                table_index, allowed, theta_tab, peak, lobe, gains, inv_two_var, rotation,
                background, lag_xy, lag_z, ideal, travel_xy, travel_z, gamma, steps,
                min_scans, tracked_out, alive_out, sums_out, scans_out, rate, counts, ml_par,
                qx, qy, delay, hist):
    """:func:`_run_row` with the ML estimator-controller (core.ml_tracker) in place of the
    half sums and eq. (8); the photon and stage arithmetic is the same. The filter's model
    is the instrument's times the factors ``ml_par[5:10]`` (1 when calibrated)."""
    e = row_episode[b]
    n = n_row[b]
    g_peak = peak[b]
    radius = lobe[b]
    neg_rot = -rotation
    m_peak = g_peak * ml_par[5]
    m_radius = radius * ml_par[6]
    m_inv_two_var = inv_two_var * ml_par[7]
    m_neg_rot = neg_rot * ml_par[8]
    m_background = background * ml_par[9]
    seed_prefix = _mix(_mix(np.uint64(seeds[e])) ^ _PHOTONS)
    # The stage starts at the origin as particle[:, 0] * 0.0 (keeping the zero's sign).
    sx = particle[e, 0, 0] * 0.0
    sy = particle[e, 0, 1] * 0.0
    sz = particle[e, 0, 2] * 0.0
    # A loop delay of m scans: scan j is measured at the stage commanded from scan
    # max(0, j - 1 - m) (hist: the last m + 1 commanded positions, a ring); (lx, ly, lz):
    # the stage's newest commanded position, which it steps from.
    ring, lx, ly, lz = _delay_ring_start(hist, delay, sx, sy, sz)
    alive = True
    tracked = 0
    acc = np.zeros(6)          # SUM_FIELDS of this row (a local: no false sharing)
    scans = 0
    iterations = int(ml_par[0])
    max_step = ml_par[1]
    init_var = ml_par[2]
    q_var = ml_par[3]
    v_gain = ml_par[4]
    lead = ml_par[10]          # m + 1: the command predicts the scan it will act on
    for i in range(n):
        qx[i] = off_x[b, i]
        qy[i] = off_y[b, i]
    # Filter state: particle estimate (stage frame), posterior covariance, drift per scan.
    first_scan = True
    hx = 0.0
    hy = 0.0
    hz = 0.0
    vx = 0.0
    vy = 0.0
    vz = 0.0
    cov = np.zeros((3, 3))
    cov[0, 0] = init_var
    cov[1, 1] = init_var
    cov[2, 2] = init_var
    mu = np.zeros(3)
    dl = np.zeros(3)
    pc = np.zeros((3, 3))
    for k in range(steps):
        xpx = particle[e, k, 0]
        xpy = particle[e, k, 1]
        xpz = particle[e, k, 2]
        total = _scan_counts(b, n, k, seed_prefix, sx, sy, sz, xpx, xpy, xpz, off_x, off_y,
                             g_peak, radius, neg_rot, inv_two_var, background, rate, counts)
        # ML: prior from the last posterior, Fisher scoring on all n counts (ml_tracker).
        if first_scan:
            mu[0] = 0.0
            mu[1] = 0.0
            mu[2] = 0.0
            for r_ in range(3):
                for c_ in range(3):
                    pc[r_, c_] = cov[r_, c_]
            first_scan = False
        else:
            mu[0] = hx + vx - sx
            mu[1] = hy + vy - sy
            mu[2] = hz + vz - sz
            for r_ in range(3):
                for c_ in range(3):
                    pc[r_, c_] = cov[r_, c_] + (q_var if r_ == c_ else 0.0)
        _inv3(pc, pc)
        dx_ = mu[0]
        dy_ = mu[1]
        dz_ = mu[2]
        for _it in range(iterations):
            tt = m_neg_rot * dz_
            ux = m_radius * np.cos(tt)
            uy = m_radius * np.sin(tt)
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            a00 = 0.0
            a01 = 0.0
            a02 = 0.0
            a11 = 0.0
            a12 = 0.0
            a22 = 0.0
            gi = m_peak * m_inv_two_var * 2.0
            for i in range(n):
                ax_ = qx[i] - dx_ - ux
                ay_ = qy[i] - dy_ - uy
                bx_ = qx[i] - dx_ + ux
                by_ = qy[i] - dy_ + uy
                ea = np.exp(-(ax_ * ax_ + ay_ * ay_) * m_inv_two_var)
                eb = np.exp(-(bx_ * bx_ + by_ * by_) * m_inv_two_var)
                lam_i = m_peak * (ea + eb) + m_background
                g0 = gi * (ea * ax_ + eb * bx_)
                g1 = gi * (ea * ay_ + eb * by_)
                g2 = m_neg_rot * gi * (ea * (-ax_ * uy + ay_ * ux) - eb * (-bx_ * uy + by_ * ux))
                w = np.float64(counts[i]) / lam_i - 1.0
                s0 += w * g0
                s1 += w * g1
                s2 += w * g2
                il = 1.0 / lam_i
                a00 += g0 * g0 * il
                a01 += g0 * g1 * il
                a02 += g0 * g2 * il
                a11 += g1 * g1 * il
                a12 += g1 * g2 * il
                a22 += g2 * g2 * il
            r0 = dx_ - mu[0]
            r1 = dy_ - mu[1]
            r2 = dz_ - mu[2]
            s0 -= pc[0, 0] * r0 + pc[0, 1] * r1 + pc[0, 2] * r2
            s1 -= pc[1, 0] * r0 + pc[1, 1] * r1 + pc[1, 2] * r2
            s2 -= pc[2, 0] * r0 + pc[2, 1] * r1 + pc[2, 2] * r2
            cov[0, 0] = a00 + pc[0, 0]
            cov[0, 1] = a01 + pc[0, 1]
            cov[0, 2] = a02 + pc[0, 2]
            cov[1, 0] = a01 + pc[1, 0]
            cov[1, 1] = a11 + pc[1, 1]
            cov[1, 2] = a12 + pc[1, 2]
            cov[2, 0] = a02 + pc[2, 0]
            cov[2, 1] = a12 + pc[2, 1]
            cov[2, 2] = a22 + pc[2, 2]
            _inv3(cov, cov)
            dl[0] = cov[0, 0] * s0 + cov[0, 1] * s1 + cov[0, 2] * s2
            dl[1] = cov[1, 0] * s0 + cov[1, 1] * s1 + cov[1, 2] * s2
            dl[2] = cov[2, 0] * s0 + cov[2, 1] * s1 + cov[2, 2] * s2
            dx_ += min(max(dl[0], -max_step), max_step)
            dy_ += min(max(dl[1], -max_step), max_step)
            dz_ += min(max(dl[2], -max_step), max_step)
        vx += v_gain * (dx_ - mu[0])
        vy += v_gain * (dy_ - mu[1])
        vz += v_gain * (dz_ - mu[2])
        hx = sx + dx_
        hy = sy + dy_
        hz = sz + dz_
        cx = hx + lead * vx
        cy = hy + lead * vy
        cz = hz + lead * vz
        alive = _account(acc, alive, sx - xpx, sy - xpy, sz - xpz, total, gamma)
        scans = k + 1
        if alive:
            tracked += 1
        elif scans >= min_scans:
            break
        if delay == 0:
            sx, sy, sz = _stage_step(sx, sy, sz, cx, cy, cz, travel_xy, travel_z, ideal,
                                     lag_xy, lag_z)
        else:
            lx, ly, lz, sx, sy, sz = _delayed_stage_step(
                hist, ring, delay, k, lx, ly, lz, cx, cy, cz, travel_xy, travel_z, ideal,
                lag_xy, lag_z)
    tracked_out[b] = tracked
    alive_out[b] = alive
    sums_out[b, :] = acc
    scans_out[b] = scans


@numba.njit(cache=True, nogil=True)
def _run_rows_ml(first, stop, seeds, particle, row_episode, n_row, off_x, off_y, sign_x,
                 sign_y, table_index, allowed, theta_tab, peak, lobe, gains, inv_two_var,
                 rotation, background, lag_xy, lag_z, ideal, travel_xy, travel_z, gamma, steps,
                 min_scans, tracked_out, alive_out, sums_out, scans_out, ml_par, delay):
    """Rows ``first .. stop - 1`` of the ML estimator-controller, in the calling thread
    (without the GIL)."""
    n_max = off_x.shape[1]
    rate = np.empty(n_max)
    counts = np.empty(n_max, dtype=np.int64)
    qx = np.empty(n_max)
    qy = np.empty(n_max)
    hist = np.empty((delay + 1, 3))
    for b in range(first, stop):
        _run_row_ml(b, seeds, particle, row_episode, n_row, off_x, off_y, sign_x, sign_y,
                    table_index, allowed, theta_tab, peak, lobe, gains, inv_two_var,
                    rotation, background, lag_xy, lag_z, ideal, travel_xy, travel_z, gamma,
                    steps, min_scans, tracked_out, alive_out, sums_out, scans_out, rate,
                    counts, ml_par, qx, qy, delay, hist)


@numba.njit(cache=True, nogil=True)
def _run_rows(first, stop, seeds, particle, row_episode, n_row, off_x, off_y, sign_x, sign_y,
              table_index, allowed, theta_tab, peak, lobe, gains, inv_two_var, rotation,
              background, lag_xy, lag_z, ideal, travel_xy, travel_z, gamma, steps, min_scans,
              tracked_out, alive_out, sums_out, scans_out, delay, loop_gains, compensate):
    """Rows ``first .. stop - 1`` of the paper's estimator-controller, in the calling thread
    (without the GIL)."""
    n_max = off_x.shape[1]
    rate = np.empty(n_max)
    counts = np.empty(n_max, dtype=np.int64)
    hist = np.empty((delay + 1, 3))
    for b in range(first, stop):
        _run_row(b, seeds, particle, row_episode, n_row, off_x, off_y, sign_x, sign_y,
                 table_index, allowed, theta_tab, peak, lobe, gains, inv_two_var, rotation,
                 background, lag_xy, lag_z, ideal, travel_xy, travel_z, gamma, steps,
                 min_scans, tracked_out, alive_out, sums_out, scans_out, rate, counts, delay,
                 loop_gains, compensate, hist)


def _spread_rows(kernel, args: tuple, n_rows: int, n_threads: int) -> None:
    """``kernel(first, stop, *args)`` over rows ``0 .. n_rows - 1`` on ``n_threads`` threads,
    the calling one included: each takes the next block of rows when it has finished one,
    a block being 1 / (2 n_threads) of the rows still to take (OpenMP's guided schedule:
    large blocks first, single rows at the end, so rows lost early leave no thread idle).
    The kernel runs without the GIL and never enters a parallel region of numba's, so a
    forked worker may run it (``threads=None`` in :func:`run_rows` still reads numba's
    thread count, which starts numba's threading layer once, idle); one thread runs
    everything in the calling thread."""
    if n_threads == 1:
        kernel(0, n_rows, *args)
        return
    lock = threading.Lock()
    taken = [0]

    def work() -> None:
        while True:
            with lock:
                first = taken[0]
                stop = min(n_rows, first + max(1, (n_rows - first) // (2 * n_threads)))
                taken[0] = stop
            if first >= n_rows:
                return
            kernel(first, stop, *args)

    with ThreadPoolExecutor(n_threads - 1, thread_name_prefix="dh_rows") as pool:
        helpers = [pool.submit(work) for _ in range(n_threads - 1)]
        work()
        for helper in helpers:
            helper.result()


def max_threads() -> int:
    """The most threads the kernel may use in this process (numba's NUMBA_NUM_THREADS)."""
    return int(numba.config.NUMBA_NUM_THREADS)


def run_rows(
    seeds: np.ndarray, particle_nm: np.ndarray, row_episode: np.ndarray, n_row: np.ndarray,
    off_x_nm: np.ndarray, off_y_nm: np.ndarray, sign_x: np.ndarray, sign_y: np.ndarray,
    table_index: np.ndarray, allowed_by_n: np.ndarray, theta_by_n: np.ndarray,
    peak_counts: np.ndarray, lobe_radius_nm: np.ndarray, gains: np.ndarray, *,
    lobe_sigma_nm: float, rotation_rad_per_nm: float, background_counts: float,
    lag_xy: float, lag_z: float, travel_xy_nm: float, travel_z_nm: float, gamma_nm: float,
    steps: int, min_scans: int = 0, threads: int | None = None,
    ml_params: np.ndarray | None = None, delay_scans: int = 0,
    loop_gains: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run B rows' closed loops to their loss (or ``steps`` scans).

    Args:
        seeds: episode seeds, ``(E,)`` uint64.
        particle_nm: trajectories, ``(E, >= steps, 3)``, nm.
        row_episode: episode of each row, ``(B,)``.
        n_row: scan points of each row, ``(B,)``.
        off_x_nm, off_y_nm: r_scan cos(phi_i), r_scan sin(phi_i), ``(B, n_max)``, nm.
        sign_x, sign_y: half-sum signs, ``(B, n_max)``.
        table_index, allowed_by_n, theta_by_n: per-n peak tables
            (:class:`~dh_tracker_tuning.core.evaluator.ScanTables`).
        peak_counts, lobe_radius_nm: G and R per row, ``(B,)``.
        gains: signed eq. (8) gains per row, ``(B, 3)``.
        lobe_sigma_nm, rotation_rad_per_nm, background_counts: shared PSF values.
        lag_xy, lag_z: per-step lag gains (1 = ideal).
        travel_xy_nm, travel_z_nm: travel half-ranges, nm.
        gamma_nm: loss threshold, nm.
        steps: scans of the episode.
        min_scans: keep simulating a lost row up to this many scans (metrics unaffected).
        threads: threads for this call (None: numba's setting, ``numba.get_num_threads()``,
            which NUMBA_NUM_THREADS bounds); with one the rows run in the calling thread.
        ml_params: None for the paper's estimator; else the ML estimator-controller
            (:mod:`~dh_tracker_control.core.ml_tracker`, its model calibrated to each row's
            G and R and the shared sigma, k_theta, N_B) with ``[iterations, max_step_nm,
            initial_var_nm2, process_var_nm2, velocity_gain, 5 model factors, m + 1]``. Its
            floating-point sums run in another order than the numpy filter's: equal to
            ~1e-12 nm, not bit for bit.
        delay_scans: the loop's delay m (scan j measured at the stage commanded from scan
            max(0, j - 1 - m), as run_episodes).
        loop_gains: ``(B, 3)``: the paper's estimator with the delay-compensated command
            and these loop gains a (None: eq. 8).

    Returns:
        ``(tracked, alive, sums, scans)``: tracked scans ``(B,)`` int64, still tracked
        ``(B,)`` bool, metric sums ``(B, 6)`` (columns :data:`SUM_FIELDS`), scans simulated
        per row ``(B,)`` int64.
    """
    n_rows = int(n_row.size)
    tracked = np.zeros(n_rows, dtype=np.int64)
    alive = np.ones(n_rows, dtype=np.bool_)
    sums = np.zeros((n_rows, len(SUM_FIELDS)))
    scans = np.zeros(n_rows, dtype=np.int64)
    # As masked_scan_rates forms it.
    inv_two_var = float(1.0 / (2.0 * np.asarray(lobe_sigma_nm, dtype=float) ** 2))
    ideal = lag_xy == 1.0 and lag_z == 1.0
    args = (np.ascontiguousarray(seeds, dtype=np.uint64),
            np.ascontiguousarray(particle_nm, dtype=np.float64),
            np.ascontiguousarray(row_episode, dtype=np.int64),
            np.ascontiguousarray(n_row, dtype=np.int64),
            np.ascontiguousarray(off_x_nm, dtype=np.float64),
            np.ascontiguousarray(off_y_nm, dtype=np.float64),
            np.ascontiguousarray(sign_x, dtype=np.float64),
            np.ascontiguousarray(sign_y, dtype=np.float64),
            np.ascontiguousarray(table_index, dtype=np.int64),
            np.ascontiguousarray(allowed_by_n, dtype=np.bool_),
            np.ascontiguousarray(theta_by_n, dtype=np.float64),
            np.ascontiguousarray(peak_counts, dtype=np.float64),
            np.ascontiguousarray(lobe_radius_nm, dtype=np.float64),
            np.ascontiguousarray(gains, dtype=np.float64),
            inv_two_var, float(rotation_rad_per_nm), float(background_counts),
            float(lag_xy), float(lag_z), bool(ideal), float(travel_xy_nm), float(travel_z_nm),
            float(gamma_nm), int(steps), int(min_scans), tracked, alive, sums, scans)
    kernel = _run_rows
    if ml_params is not None:
        args = args + (np.ascontiguousarray(ml_params, dtype=np.float64), int(delay_scans))
        kernel = _run_rows_ml
    else:
        compensate = loop_gains is not None
        gains_a = np.zeros((n_rows, 3)) if loop_gains is None else loop_gains
        args = args + (int(delay_scans), np.ascontiguousarray(gains_a, dtype=np.float64),
                       bool(compensate))
    n_threads = numba.get_num_threads() if threads is None else int(threads)
    _spread_rows(kernel, args, n_rows, max(1, min(n_threads, n_rows)))
    return tracked, alive, sums, scans

"""Reproduce the numbers of docs/paper_study.md: which reading of the paper tracks.

The paper's Fig. 4 example (G = 22.565, R = 1200 nm, n = 15, r_scan = 971.9 nm,
k3 = 62.19 nm/rad, k_theta = 0.1 rad/nm, k1 = k2 = 2, sigma_DH = 200 nm, N_B = 1, 2 kHz,
gamma = 500 nm, D = 1 um^2/s) is run under several readings of its parameters:

* geometry ``literal``: lobes R = 1200 nm from the particle, scan circle r = 971.9 nm;
* geometry ``swapped``: lobes 971.9 nm from the particle, scan circle 1200 nm (default);
* geometry ``half_r``: R = 1200 nm read as the full lobe separation (lobes 600 nm from the
  particle), scan circle 971.9 nm;
* k_theta in {0.1, 0.01, 0.003, 0.001} rad/nm;
* the signs s_xy, s_z of eq. (8) (``ControllerConfig.xy_error_sign`` / ``z_error_sign``).

It computes, with the public core API only:

1. the linearised xy loop: d(e_x, e_y)/d(x_p, y_p) from noise-free expected counts by
   central finite differences, vs the lobe orientation theta, and whether the per-scan
   error map I - s k J is contracting for s = +1 / -1;
2. the z loop: per-scan gain k3 k_theta, wrap range of theta_hat, and the staircase of the
   noise-free theta_hat vs z;
3. closed-loop episodes over the readings grid, then longer runs of the default and of the
   best reading of each other geometry.

Usage::

    python -m dh_tracker_tuning.paper_study --out docs/paper_study_results.json [--quick]

``--quick`` uses fewer seeds, shorter episodes and a coarser orientation grid (< 1 min).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from dh_tracker_control.core import ControllerConfig, estimate
from dh_tracker_sim.core import MotionConfig, PsfConfig, ScanConfig
from dh_tracker_sim.core.instrument import expected_scan_counts
from dh_tracker_sim.core.physics import scan_angles_rad

from .core.episode import EpisodeConfig, run_episodes

__all__ = [
    "GEOMETRIES",
    "K_THETAS",
    "PAPER",
    "Reading",
    "episode_config",
    "equilibrium_offset",
    "main",
    "run_study",
    "theta_hat_noise",
    "theta_hat_staircase",
    "xy_sensitivity",
    "z_loop_table",
]

#: The Fig. 4 example as printed (Sec. IV) and its reported results.
PAPER = {
    "peak_counts": 22.565,
    "R_nm": 1200.0,
    "n_points": 15,
    "r_scan_nm": 971.9,
    "k3_nm_per_rad": 62.19,
    "k_theta_rad_per_nm": 0.1,
    "k12_nm_per_count": 2.0,
    "sigma_nm": 200.0,
    "background_counts": 1.0,
    "rate_hz": 2000.0,
    "gamma_nm": 500.0,
    "diffusion_um2_per_s": 1.0,
    "reported": {"tracking_time_s": 30.0, "error_xy_nm": 76.5, "error_xyz_nm": 104.0,
                 "kcps_per_lobe": 40.0},
}

#: (lobe_radius_nm, scan_radius_nm) of each geometry reading.
GEOMETRIES = {
    "literal": (1200.0, 971.9),
    "swapped": (971.9, 1200.0),
    "half_r": (600.0, 971.9),
}
K_THETAS = (0.1, 0.01, 0.003, 0.001)
SIGNS = (1, -1)


@dataclass(frozen=True)
class Reading:
    """One reading of the paper's parameters."""

    geometry: str
    k_theta: float
    s_xy: int
    s_z: int

    @property
    def name(self) -> str:
        return f"{self.geometry} k_theta={self.k_theta:g} s_xy={self.s_xy:+d} s_z={self.s_z:+d}"

    def as_dict(self) -> dict:
        lobe, scan = GEOMETRIES[self.geometry]
        return {"geometry": self.geometry, "lobe_radius_nm": lobe, "scan_radius_nm": scan,
                "rotation_rad_per_nm": self.k_theta, "xy_error_sign": self.s_xy,
                "z_error_sign": self.s_z}


DEFAULT_READING = Reading("swapped", 0.001, 1, -1)
AS_PRINTED = Reading("literal", 0.1, 1, 1)


def psf_scan(geometry: str, k_theta: float = 0.001,
             n_points: int = 15) -> tuple[PsfConfig, ScanConfig]:
    """The paper's PSF and scan with ``geometry``'s lobe and scan radii."""
    lobe, scan = GEOMETRIES[geometry]
    psf = PsfConfig(peak_counts=PAPER["peak_counts"], lobe_radius_nm=lobe,
                    lobe_sigma_nm=PAPER["sigma_nm"], rotation_rad_per_nm=k_theta,
                    background_counts=PAPER["background_counts"])
    return psf, ScanConfig(n_points=n_points, scan_radius_nm=scan, rate_hz=PAPER["rate_hz"])


def episode_config(reading: Reading, duration_s: float) -> EpisodeConfig:
    """The paper's Fig. 4 example under ``reading``."""
    psf, scan = psf_scan(reading.geometry, reading.k_theta, PAPER["n_points"])
    ctrl = ControllerConfig(k1_nm_per_count=PAPER["k12_nm_per_count"],
                            k2_nm_per_count=PAPER["k12_nm_per_count"],
                            k3_nm_per_rad=PAPER["k3_nm_per_rad"],
                            xy_error_sign=reading.s_xy, z_error_sign=reading.s_z,
                            rotation_rad_per_nm=reading.k_theta)
    return EpisodeConfig(psf=psf, scan=scan,
                         motion=MotionConfig(diffusion_um2_per_s=PAPER["diffusion_um2_per_s"]),
                         controller=ctrl, gamma_nm=PAPER["gamma_nm"], duration_s=duration_s)


# --------------------------------------------------------------------------- xy loop


def _errors(particle: np.ndarray, psf: PsfConfig, scan: ScanConfig) -> np.ndarray:
    """Noise-free (e_x, e_y) for particles ``(B, 3)``, the scan centred at the origin."""
    counts = expected_scan_counts(np.zeros_like(particle), particle, psf, scan)
    est = estimate(counts, scan_angles_rad(scan.n_points))
    return np.stack([est.e_x, est.e_y], axis=-1)


def xy_sensitivity(geometry: str, n_theta: int = 180, n_points: int = 15,
                   step_nm: float = 1.0) -> dict:
    """Linearised xy error signals vs lobe orientation, noise-free, for a centred particle.

    J(theta) = d(e_x, e_y) / d(x_p, y_p) by central differences (counts/nm). The lobe
    orientation theta is set through z_p = -theta / k_theta. The per-scan error map of
    eq. (8) is d[k+1] = (I - s k1 J) d[k] for d = x_p - x_s (noise and offset ignored);
    it contracts when its spectral radius is < 1.
    """
    k_theta = 0.001
    psf, scan = psf_scan(geometry, k_theta, n_points)
    thetas = np.pi * np.arange(n_theta) / n_theta
    base = np.zeros((n_theta, 3))
    base[:, 2] = -thetas / k_theta
    jac = np.empty((n_theta, 2, 2))
    for axis in range(2):
        plus, minus = base.copy(), base.copy()
        plus[:, axis] += step_nm
        minus[:, axis] -= step_nm
        jac[:, :, axis] = (_errors(plus, psf, scan) - _errors(minus, psf, scan)) / (2 * step_nm)
    offset = _errors(base, psf, scan)
    u = np.stack([np.cos(thetas), np.sin(thetas)], axis=-1)      # along the lobe axis
    v = np.stack([-np.sin(thetas), np.cos(thetas)], axis=-1)     # perpendicular
    radial = np.einsum("bi,bij,bj->b", u, jac, u)
    tangential = np.einsum("bi,bij,bj->b", v, jac, v)
    k1 = PAPER["k12_nm_per_count"]
    rho = {}
    for s in SIGNS:
        a = np.eye(2)[None] - s * k1 * jac
        rho[s] = np.max(np.abs(np.linalg.eigvals(a)), axis=-1)

    def stats(x: np.ndarray) -> dict:
        return {"min": float(np.min(x)), "mean": float(np.mean(x)), "max": float(np.max(x))}

    lobe, r_scan = GEOMETRIES[geometry]
    every = max(1, n_theta // 12)
    return {
        "geometry": geometry, "lobe_radius_nm": lobe, "scan_radius_nm": r_scan,
        "n_points": n_points, "n_theta": n_theta, "fd_step_nm": step_nm,
        "dex_dx": stats(jac[:, 0, 0]), "dey_dy": stats(jac[:, 1, 1]),
        "radial": stats(radial), "tangential": stats(tangential),
        "offset_ex": stats(offset[:, 0]), "offset_ey": stats(offset[:, 1]),
        "offset_ex_at_theta_pi_2": float(offset[n_theta // 2, 0]) if n_theta % 2 == 0 else None,
        "contracting_fraction": {f"s_xy={s:+d}": float(np.mean(rho[s] < 1.0)) for s in SIGNS},
        "max_spectral_radius": {f"s_xy={s:+d}": float(np.max(rho[s])) for s in SIGNS},
        "samples": [{"theta_rad": float(thetas[i]), "dex_dx": float(jac[i, 0, 0]),
                     "dey_dy": float(jac[i, 1, 1]), "radial": float(radial[i]),
                     "tangential": float(tangential[i]), "offset_ex": float(offset[i, 0]),
                     "offset_ey": float(offset[i, 1])}
                    for i in range(0, n_theta, every)],
    }


def equilibrium_offset(geometry: str, n_points: int = 15, n_theta: int = 36,
                       iterations: int = 600) -> dict:
    """Where the noise-free xy loop settles, |x_s - x_p|, for a fixed lobe angle theta.

    Iterates x_s += s_xy k1 (e_x, e_y) (s_xy = +1) on expected counts with the particle
    fixed at the origin and z_p = -theta / k_theta (focus at 0). With an odd number of
    points the halves are unequal and the fixed point is off-centre.
    """
    k_theta = 0.001
    psf, scan = psf_scan(geometry, k_theta, n_points)
    thetas = np.pi * np.arange(n_theta) / n_theta
    particle = np.zeros((n_theta, 3))
    particle[:, 2] = -thetas / k_theta
    stage = np.zeros((n_theta, 3))
    angles = scan_angles_rad(n_points)
    k1 = PAPER["k12_nm_per_count"]
    for _ in range(iterations):
        est = estimate(expected_scan_counts(stage, particle, psf, scan), angles)
        stage[:, 0] += k1 * est.e_x
        stage[:, 1] += k1 * est.e_y
    dist = np.hypot(stage[:, 0], stage[:, 1])
    every = max(1, n_theta // 12)
    return {
        "geometry": geometry, "n_points": n_points, "n_theta": n_theta,
        "mean_nm": float(np.mean(dist)), "max_nm": float(np.max(dist)),
        "at_theta_0_nm": float(dist[0]),
        "residual_counts": float(np.max(np.abs(np.stack([est.e_x, est.e_y])))),
        "samples": [{"theta_rad": float(thetas[i]), "offset_nm": float(dist[i]),
                     "dx_nm": float(stage[i, 0]), "dy_nm": float(stage[i, 1])}
                    for i in range(0, n_theta, every)],
    }


# --------------------------------------------------------------------------- z loop


def z_loop_table(k_thetas=(0.1, 0.01, 0.003, 0.001)) -> list[dict]:
    """Per-scan z-loop gain and wrap range of theta_hat for each k_theta.

    With theta_hat ~ theta = -k_theta (z_p - z_f) (eq. 4) and z_f += s_z k3 theta_hat, the
    axial error e_z = z_p - z_f obeys e_z[k+1] = (1 + s_z L) e_z[k] + w[k], L = k3 k_theta,
    w ~ N(0, 2 D T). theta_hat lives in [-pi/2, pi/2): it wraps every pi / k_theta of z,
    and beyond +/- pi / (2 k_theta) the sign of the feedback flips. For s_z = -1 and
    0 < L < 2 the stationary std of e_z from diffusion alone is sigma_w / sqrt(2 L - L^2).
    """
    k3 = PAPER["k3_nm_per_rad"]
    step_rms = math.sqrt(2.0 * PAPER["diffusion_um2_per_s"] * 1e6 / PAPER["rate_hz"])
    rows = []
    for k in k_thetas:
        gain = k3 * k
        half = math.pi / (2.0 * k)
        stable = abs(1.0 - gain) < 1.0
        rows.append({
            "k_theta_rad_per_nm": k,
            "loop_gain_k3_ktheta": gain,
            "factor_s_z_plus": 1.0 + gain,
            "factor_s_z_minus": 1.0 - gain,
            "stable_s_z_minus": bool(stable),
            "stable_s_z_plus": False,
            "settling_scans_s_z_minus": (1.0 / gain) if 0 < gain < 1 else None,
            "wrap_period_nm": math.pi / k,
            "unambiguous_half_range_nm": half,
            "half_range_exceeds_gamma": bool(half > PAPER["gamma_nm"]),
            "step_rms_nm": step_rms,
            "p_step_beyond_half_range": math.erfc(half / (step_rms * math.sqrt(2.0))),
            "z_std_diffusion_only_nm": (step_rms / math.sqrt(2 * gain - gain**2))
            if stable else None,
        })
    return rows


def theta_hat_noise(geometry: str, n_draws: int = 4000, seed: int = 0) -> dict:
    """Scatter of theta_hat for a centred particle, Poisson counts, random orientation.

    The lobe angle is drawn uniformly in [0, pi); the error theta_hat - theta is wrapped to
    [-pi/2, pi/2). Also returns the same for noise-free counts (quantisation alone) and
    the z jitter k3 * rms that one scan's estimate puts on the focus.
    """
    k_theta = 0.001
    psf, scan = psf_scan(geometry, k_theta, PAPER["n_points"])
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.0, np.pi, n_draws)
    particle = np.zeros((n_draws, 3))
    particle[:, 2] = -theta / k_theta
    rate = expected_scan_counts(np.zeros_like(particle), particle, psf, scan)
    angles = scan_angles_rad(scan.n_points)

    def wrapped(th: np.ndarray) -> np.ndarray:
        return np.mod(th - theta + np.pi / 2, np.pi) - np.pi / 2

    err = wrapped(estimate(rng.poisson(rate), angles).theta_hat)
    err0 = wrapped(estimate(rate, angles).theta_hat)
    rms = float(np.sqrt(np.mean(err**2)))
    return {
        "geometry": geometry, "n_draws": n_draws,
        "mean_expected_counts_per_scan": float(np.mean(np.sum(rate, axis=-1))),
        "mean_peak_point_counts": float(np.mean(np.max(rate, axis=-1))),
        "rms_error_rad": rms,
        "bias_rad": float(np.mean(err)),
        "outlier_fraction_gt_pi_4": float(np.mean(np.abs(err) > np.pi / 4)),
        "rms_error_noise_free_rad": float(np.sqrt(np.mean(err0**2))),
        "focus_jitter_per_scan_nm": PAPER["k3_nm_per_rad"] * rms,
    }


def theta_hat_staircase(geometry: str, k_theta: float = 0.001, n_points: int = 15,
                        dz_nm: float = 1.0) -> dict:
    """Noise-free theta_hat vs z over one wrap period, particle centred in xy.

    Returns the quantisation step of theta_hat, the longest flat run (nm of z over which
    theta_hat does not change), the flat run that contains z = 0 and theta_hat(0).
    """
    psf, scan = psf_scan(geometry, k_theta, n_points)
    period = math.pi / k_theta
    z = np.arange(-period / 2, period / 2, dz_nm)
    particle = np.zeros((z.size, 3))
    particle[:, 2] = z
    counts = expected_scan_counts(np.zeros_like(particle), particle, psf, scan)
    th = estimate(counts, scan_angles_rad(n_points)).theta_hat
    th = np.round(th, 9)
    change = np.flatnonzero(np.diff(th) != 0.0)
    edges = np.concatenate([[-1], change, [z.size - 1]])
    runs = np.diff(edges) * dz_nm
    i0 = int(np.argmin(np.abs(z)))
    run0 = int(np.searchsorted(edges, i0, side="left")) - 1
    levels = np.unique(th)
    steps = np.diff(levels)
    return {
        "geometry": geometry, "k_theta_rad_per_nm": k_theta, "n_points": n_points,
        "levels": int(levels.size),
        "theta_step_rad": float(np.median(steps)) if steps.size else None,
        "longest_flat_nm": float(np.max(runs)),
        "flat_run_at_z0_nm": float(runs[max(run0, 0)]),
        "theta_hat_at_z0_rad": float(th[i0]),
    }


# --------------------------------------------------------------------------- closed loop


def closed_loop(reading: Reading, seeds, duration_s: float) -> dict:
    t0 = time.perf_counter()
    m = run_episodes(episode_config(reading, duration_s), np.asarray(seeds)).metrics
    s = m.summary()
    s.update({
        **reading.as_dict(),
        "name": reading.name,
        "seeds": [int(x) for x in seeds],
        "duration_s": duration_s,
        "median_tracking_time_s": float(np.median(m.tracking_time_s)),
        "min_tracking_time_s": float(np.min(m.tracking_time_s)),
        "full_duration_fraction": float(np.mean(~m.lost)),
        "std_tracking_time_s": float(np.std(m.tracking_time_s)),
        "seed_std_error_xy_nm": float(np.nanstd(m.error_xy_nm)),
        "seed_std_error_xyz_nm": float(np.nanstd(m.error_xyz_nm)),
        "seed_range_error_xyz_nm": [float(np.nanmin(m.error_xyz_nm)),
                                    float(np.nanmax(m.error_xyz_nm))],
        # Detected counts split evenly over the two lobes (background included), as a
        # reader of Fig. 4(c) would; signal_kcps_per_lobe subtracts n N_B first.
        "total_kcps_per_lobe": s["count_rate_kcps"] / 2.0,
        "wall_s": time.perf_counter() - t0,
    })
    return s


def _rank(row: dict) -> tuple:
    xyz = row["error_xyz_nm"]
    return (row["tracking_time_s"], -(xyz if math.isfinite(xyz) else 1e9))


def run_study(quick: bool = False, log=print) -> dict:
    """Everything in docs/paper_study.md, as a JSON-serialisable dict."""
    if quick:
        n_theta, grid_seeds, grid_dur = 36, range(4), 1.0
        long_seeds, long_dur = range(100, 108), 3.0
        fine_seeds, fine_dur = range(200, 204), 1.0
    else:
        n_theta, grid_seeds, grid_dur = 180, range(8), 3.0
        long_seeds, long_dur = range(100, 120), 30.0
        fine_seeds, fine_dur = range(200, 208), 10.0
    t0 = time.perf_counter()
    out: dict = {"paper": PAPER, "quick": quick,
                 "command": "python -m dh_tracker_tuning.paper_study"
                            + (" --quick" if quick else "")}

    sens = [xy_sensitivity(g, n_theta) for g in GEOMETRIES]
    sens.append(xy_sensitivity("literal", n_theta, n_points=16))
    sens.append(xy_sensitivity("swapped", n_theta, n_points=16))
    out["xy_sensitivity"] = sens
    log("\nLinearised xy loop (noise-free, centred particle), counts/nm, over lobe angle theta")
    log(f"{'geometry':9} {'n':>3} {'lobe':>7} {'scan':>7} | {'de_x/dx min/mean/max':>24} | "
        f"{'radial':>7} {'tangent':>7} | {'contract +1':>11} {'-1':>5} | {'offset e_x':>15}")
    for r in sens:
        d = r["dex_dx"]
        log(f"{r['geometry']:9} {r['n_points']:3d} {r['lobe_radius_nm']:7.1f} "
            f"{r['scan_radius_nm']:7.1f} | {d['min']:+7.3f} {d['mean']:+7.3f} {d['max']:+7.3f} "
            f"  | {r['radial']['mean']:+7.3f} {r['tangential']['mean']:+7.3f} | "
            f"{r['contracting_fraction']['s_xy=+1']:11.2f} "
            f"{r['contracting_fraction']['s_xy=-1']:5.2f} | "
            f"{r['offset_ex']['min']:+6.1f}..{r['offset_ex']['max']:+6.1f}")

    eq = [equilibrium_offset("swapped", 15), equilibrium_offset("swapped", 16)]
    out["xy_equilibrium_offset"] = eq
    log("\nNoise-free xy fixed point |x_s - x_p| vs lobe angle (swapped, s_xy = +1)")
    for r in eq:
        log(f"  n={r['n_points']:2d}: theta=0 {r['at_theta_0_nm']:6.1f} nm, "
            f"mean {r['mean_nm']:6.1f}, "
            f"max {r['max_nm']:6.1f} nm; by theta (deg): "
            + " ".join(f"{math.degrees(x['theta_rad']):.0f}:{x['offset_nm']:.0f}"
                       for x in r["samples"]))

    out["z_loop"] = z_loop_table()
    log("\nz loop: e_z[k+1] = (1 + s_z k3 k_theta) e_z[k]; theta_hat wraps every pi/k_theta")
    log(f"{'k_theta':>8} {'k3*k_th':>8} {'1-L (s_z=-1)':>13} {'1+L':>6} {'wrap nm':>8} "
        f"{'+/- nm':>8} {'step rms':>8} {'P(step>half)':>12} {'z std (diff.)':>13}")
    for r in out["z_loop"]:
        log(f"{r['k_theta_rad_per_nm']:8g} {r['loop_gain_k3_ktheta']:8.3f} "
            f"{r['factor_s_z_minus']:13.3f} {r['factor_s_z_plus']:6.3f} "
            f"{r['wrap_period_nm']:8.1f} {r['unambiguous_half_range_nm']:8.1f} "
            f"{r['step_rms_nm']:8.1f} {r['p_step_beyond_half_range']:12.3g} "
            f"{r['z_std_diffusion_only_nm'] or float('nan'):13.1f}")

    noise = [theta_hat_noise(g, 1000 if quick else 4000) for g in GEOMETRIES]
    out["theta_hat_noise"] = noise
    log("\ntheta_hat scatter, centred particle, Poisson counts, random lobe angle (n = 15)")
    for r in noise:
        log(f"  {r['geometry']:8} counts/scan={r['mean_expected_counts_per_scan']:5.1f} "
            f"peak point={r['mean_peak_point_counts']:5.1f}  rms={r['rms_error_rad']:.3f} rad "
            f"(noise-free {r['rms_error_noise_free_rad']:.3f})  bias={r['bias_rad']:+.3f}  "
            f"|err|>pi/4: {r['outlier_fraction_gt_pi_4']:.3f}  "
            f"k3*rms={r['focus_jitter_per_scan_nm']:5.1f} nm")

    # The noise-free staircase depends on the lobe angle only, not on R or r_scan.
    stair = [theta_hat_staircase("swapped", 0.003), theta_hat_staircase("swapped", 0.001),
             theta_hat_staircase("swapped", 0.001, n_points=16)]
    out["theta_hat_staircase"] = stair
    log("\nNoise-free theta_hat vs z, centred particle: quantisation and flat runs")
    for r in stair:
        log(f"  n={r['n_points']:2d} k_theta={r['k_theta_rad_per_nm']:<6g} levels={r['levels']:3d} "
            f"step={r['theta_step_rad']:.3f} rad  longest flat={r['longest_flat_nm']:6.0f} nm  "
            f"flat at z=0: {r['flat_run_at_z0_nm']:5.0f} nm  "
            f"theta_hat(0)={r['theta_hat_at_z0_rad']:+.3f}")

    grid = []
    log(f"\nReadings grid: {len(grid_seeds)} seeds x {grid_dur:g} s (T = mean tracking time)")
    log(f"{'reading':46} {'T s':>6} {'full':>5} {'E_xy':>6} {'E_xyz':>6} {'MAE z':>6} "
        f"{'C/scan':>6}")
    for g in GEOMETRIES:
        for k in K_THETAS:
            for sxy in SIGNS:
                for sz in SIGNS:
                    row = closed_loop(Reading(g, k, sxy, sz), grid_seeds, grid_dur)
                    grid.append(row)
                    log(f"{row['name']:46} {row['tracking_time_s']:6.3f} "
                        f"{row['full_duration_fraction']:5.2f} {row['error_xy_nm']:6.1f} "
                        f"{row['error_xyz_nm']:6.1f} {row['mae_z_nm']:6.1f} "
                        f"{row['mean_counts_per_scan']:6.1f}")
    out["grid"] = grid

    scan_k = (0.001, 0.0015, 0.002, 0.0025, 0.003)
    fine = [closed_loop(Reading("swapped", k, 1, -1), fine_seeds, fine_dur) for k in scan_k]
    out["k_theta_scan"] = fine
    log(f"\nk_theta scan, swapped geometry, s_xy=+1, s_z=-1: {len(fine_seeds)} seeds x "
        f"{fine_dur:g} s")
    for row in fine:
        log(f"  k_theta={row['rotation_rad_per_nm']:<7g} T={row['tracking_time_s']:6.2f} s  "
            f"E_xy={row['error_xy_nm']:5.1f}  E_xyz={row['error_xyz_nm']:6.1f}  "
            f"MAE z={row['mae_z_nm']:5.1f} nm")

    # The default, the paper as printed, the best grid reading of each geometry, and the
    # default geometry with the printed k_theta and signs and with k_theta = 0.01.
    long_readings = [DEFAULT_READING, AS_PRINTED]
    for g in GEOMETRIES:
        best = max((r for r in grid if r["geometry"] == g), key=_rank)
        long_readings.append(Reading(g, best["rotation_rad_per_nm"], best["xy_error_sign"],
                                     best["z_error_sign"]))
    long_readings.append(Reading("swapped", 0.1, 1, 1))
    long_readings.append(Reading("swapped", 0.01, 1, -1))
    long_readings.append(Reading("half_r", 0.001, 1, -1))
    seen, unique = set(), []
    for r in long_readings:
        if r not in seen:
            seen.add(r)
            unique.append(r)
    rep = PAPER["reported"]
    log(f"\nLong runs: {len(long_seeds)} seeds x {long_dur:g} s (paper: T = 30 s, "
        f"E_xy = {rep['error_xy_nm']}, E_xyz = {rep['error_xyz_nm']}, "
        f"~{rep['kcps_per_lobe']:g} kcps/lobe)")
    log(f"{'reading':46} {'T s':>7} {'full':>5} {'E_xy':>6} {'E_xyz':>6} "
        f"{'MAE x/y/z':>14} {'C/scan':>6} {'kcps/lobe':>9} {'sig':>5} {'sd E_xyz':>8}")
    longs = []
    for r in unique:
        row = closed_loop(r, long_seeds, long_dur)
        longs.append(row)
        log(f"{row['name']:46} {row['tracking_time_s']:7.3f} {row['full_duration_fraction']:5.2f} "
            f"{row['error_xy_nm']:6.1f} {row['error_xyz_nm']:6.1f} "
            f"{row['mae_x_nm']:4.0f}/{row['mae_y_nm']:3.0f}/{row['mae_z_nm']:3.0f}    "
            f"{row['mean_counts_per_scan']:6.1f} {row['total_kcps_per_lobe']:9.1f} "
            f"{row['signal_kcps_per_lobe']:5.1f} {row['seed_std_error_xyz_nm']:8.1f}")
    out["long_runs"] = longs
    out["wall_s"] = time.perf_counter() - t0
    log(f"\nwall time {out['wall_s']:.1f} s")
    return out


def _clean(obj):
    """NaN/inf -> None so that the JSON is standard."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    parser.add_argument("--quick", action="store_true",
                        help="few seeds, short episodes (< 1 min); for tests")
    args = parser.parse_args(argv)
    result = run_study(quick=args.quick)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(_clean(result), f, indent=1)
            f.write("\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A figure of one tracking episode from a bag (matplotlib, Agg; no ROS).

Panels: the 3D paths of the particle and the scan centre; x, y and z against time with a
zoom on the last 50 ms; counts per lobe; the lateral and axial error (particle - scan
centre, or without ground truth the estimator's own error signals); the loop's delay and
deadline misses (from /loop/timing, in real time). What the bag lacks is left out and
named in one line under the title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .run import RunData, load_run

__all__ = ["draw_run", "plot_run"]

PARTICLE, CENTRE, LOBE1, LOBE2 = "#1f9bd1", "#f07318", "#c2187a", "#6a3d9a"
ZOOM_S = 0.05


def _mean(values: np.ndarray, n: int) -> np.ndarray:
    """Moving mean over n samples (same length; shorter windows at the ends), of the
    finite samples only; NaN where ``values`` is NaN (a gap stays a gap)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0 or n <= 1:
        return v
    k = np.ones(n)
    finite = np.isfinite(v)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.convolve(np.where(finite, v, 0.0), k, "same") / np.convolve(
            finite.astype(float), k, "same")
    out[~finite] = np.nan
    return out


def _gapped(index: np.ndarray, *columns: np.ndarray) -> list[np.ndarray]:
    """``columns`` (each of len(index) rows) with a NaN row wherever scans are missing
    (a jump of the scan index), so that a line is broken there instead of drawn across."""
    cut = np.flatnonzero(np.diff(index) > 1) + 1
    out = []
    for c in columns:
        c = np.asarray(c, dtype=float)
        out.append(np.insert(c, cut, np.nan, axis=0))
    return out


def _title(run: RunData) -> str:
    mode = "lockstep" if run.lockstep else "real time"
    parts = [f"{Path(run.bag).name}: episode {run.episode_index}", mode]
    if run.seed is not None:
        parts.append(f"seed {run.seed}")
    if run.diffusion_m2_per_s is not None:
        parts.append(f"D = {run.diffusion_m2_per_s * 1e12:g} um^2/s")
    parts.append(f"{run.t[-1] if run.t.size else 0:.2f} s, {run.t.size} scans")
    if run.scan_index.size:
        span = int(run.scan_index[-1] - run.scan_index[0] + 1)
        if span > run.t.size:
            parts[-1] += f" ({span - run.t.size} of scans {run.scan_index[0]}.." \
                         f"{run.scan_index[-1]} missing: gaps in the lines)"
    if run.tracking_time_s is not None:
        parts.append(f"T_track = {run.tracking_time_s:.3f} s"
                     + (" (lost)" if run.lost else ""))
    if run.error_xy_m is not None:
        parts.append(f"E_xy = {run.error_xy_m * 1e9:.0f} nm")
    return ", ".join(parts)


def missing_line(run: RunData) -> str:
    """One line naming what the bag lacks (empty when it has everything)."""
    return ("not in the bag: " + "; ".join(run.missing)) if run.missing else ""


def draw_run(run: RunData, png: str | Path) -> None:
    """Write the figure of ``run`` to ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_scan = run.t
    t, c_um = _gapped(run.scan_index, run.t, run.centre_m * 1e6)
    truth_um = None if run.truth_m is None else _gapped(run.scan_index, run.truth_m * 1e6)[0]
    fig = plt.figure(figsize=(16, 11), layout="constrained")
    grid = fig.add_gridspec(4, 2, width_ratios=[1.0, 1.25])
    fig.suptitle(_title(run) + ("\n" + missing_line(run) if run.missing else ""),
                 fontsize=11)

    ax3 = fig.add_subplot(grid[0:2, 0], projection="3d")
    if truth_um is not None:
        ax3.plot(*truth_um.T, color=PARTICLE, lw=0.8, label="particle (ground truth)")
    ax3.plot(*c_um.T, color=CENTRE, lw=0.8, alpha=0.8, label="scan centre")
    ax3.scatter(*c_um[0], color="k", s=20, label="start")
    ax3.set_xlabel("x (um)")
    ax3.set_ylabel("y (um)")
    ax3.set_zlabel("z (um)")
    ax3.set_title("3D paths")
    ax3.legend(loc="upper left", fontsize=8)

    for row, (axis, name) in enumerate(zip(range(3), "xyz", strict=True)):
        ax = fig.add_subplot(grid[row, 1])
        if truth_um is not None:
            ax.plot(t, truth_um[:, axis], color=PARTICLE, lw=0.8, label="particle")
        ax.plot(t, c_um[:, axis], color=CENTRE, lw=0.8, label="scan centre")
        ax.set_ylabel(f"{name} (um)")
        if row == 0:
            ax.set_title(f"position against time (inset: the last {ZOOM_S * 1e3:.0f} ms, "
                         "one point per scan)")
            ax.legend(loc="upper left", fontsize=8)
        if t_scan.size > 2:
            # room on the right for the inset, so that it hides none of the episode
            ax.set_xlim(t_scan[0], t_scan[-1] + 0.32 * (t_scan[-1] - t_scan[0]))
            ax.set_xticks([x for x in ax.get_xticks() if t_scan[0] <= x <= t_scan[-1]])
            zoom = t >= t_scan[-1] - ZOOM_S
            inset = ax.inset_axes([0.78, 0.08, 0.21, 0.84])
            if truth_um is not None:
                inset.plot(t[zoom], truth_um[zoom, axis], ".-", color=PARTICLE, lw=0.6,
                           ms=2)
            inset.plot(t[zoom], c_um[zoom, axis], ".-", color=CENTRE, lw=0.6, ms=2)
            inset.tick_params(labelsize=6)
            inset.set_facecolor("#f7f7f7")
        ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[2, 0])
    n = max(1, int(round(0.01 / max(float(np.median(np.diff(t_scan))), 1e-9)))) \
        if t_scan.size > 1 else 1
    lobes, total = _gapped(run.scan_index, run.lobe_counts, run.total_counts)
    ax.plot(t, _mean(lobes[:, 0], n), color=LOBE1, lw=0.8, label="lobe 1 (peak)")
    ax.plot(t, _mean(lobes[:, 1], n), color=LOBE2, lw=0.8, label="lobe 2")
    ax.plot(t, _mean(total, n), color="0.4", lw=0.8, label="total")
    ax.set_ylabel("counts per scan")
    ax.set_title(f"counts per lobe (each point counts for the nearer peak; "
                 f"{n}-scan mean)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[3, 1])
    err = None if run.error_m is None else _gapped(run.scan_index, run.error_m)[0]
    if err is not None:
        lateral = np.hypot(err[:, 0], err[:, 1]) * 1e9
        ax.plot(t, lateral, color="#2b8a3e", lw=0.5, alpha=0.45)
        ax.plot(t, err[:, 2] * 1e9, color="#a61e4d", lw=0.5, alpha=0.45)
        ax.plot(t, _mean(lateral, n), color="#2b8a3e", lw=1.2,
                label=f"lateral |e_xy| (thin: per scan; thick: {n}-scan mean)")
        ax.plot(t, _mean(err[:, 2] * 1e9, n), color="#a61e4d", lw=1.2, label="axial e_z")
        ax.set_title("error: particle - scan centre")
        ax.set_ylabel("nm")
    elif run.est_t.size:
        ax.plot(run.est_t, run.z_error_m * 1e9, color="#a61e4d", lw=0.7,
                label="axial: estimated z_error (nm)")
        ax2 = ax.twinx()
        ax2.plot(run.est_t, np.hypot(*run.e_xy_counts.T), color="#2b8a3e", lw=0.5,
                 alpha=0.7, label="lateral: |(e_x, e_y)| (counts)")
        ax2.set_ylabel("counts")
        ax2.legend(loc="upper right", fontsize=8)
        ax.set_title("no ground truth: the estimator's error signals")
        ax.set_ylabel("nm")
    if run.tracking_time_s is not None and run.lost:
        ax.axvline(run.tracking_time_s, color="k", ls="--", lw=0.8, label="lost (T_track)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[3, 0])
    if run.timing_t.size:
        ax.plot(run.timing_t, run.delay_scans, color="0.3", lw=0.7,
                label="delay: scans from the command's scan")
        ax.set_ylabel("delay (scans)")
        ax2 = ax.twinx()
        ax2.plot(run.timing_t, np.cumsum(run.deadline_missed), color="#e03131", lw=1.0,
                 label=f"deadline misses (cumulative; {int(run.deadline_missed.sum())} of "
                       f"{run.deadline_missed.size})")
        ax2.set_ylabel("misses")
        ax2.legend(loc="lower right", fontsize=8)
        ax.legend(loc="upper left", fontsize=8)
        ax.set_title("loop timing (/loop/timing)")
    else:
        why = ("lockstep: the loop waits for every command, no deadlines" if run.lockstep
               else "the instrument did not publish /loop/timing")
        ax.text(0.5, 0.5, f"no loop timing in this bag\n({why})", ha="center",
                va="center", transform=ax.transAxes, color="0.4")
        ax.set_title("loop timing")
        ax.set_yticks([])
        if t_scan.size > 1:
            ax.set_xlim(t_scan[0], t_scan[-1])
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_run(bag: str | Path, png: str | Path, episode: int | None = None) -> str:
    """Draw episode ``episode`` (default: the first) of ``bag`` into ``png``; returns the
    line naming what the bag lacks ('' when nothing).

    Raises:
        BagError: the bag cannot be read or has no such episode.
    """
    run = load_run(bag, episode)
    draw_run(run, png)
    return missing_line(run)

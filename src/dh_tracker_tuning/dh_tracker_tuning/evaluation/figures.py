"""Fig. 4 and Fig. 5 of the paper, from results.json rows and a recorded episode (PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["fig4", "fig5", "fig_compare", "record_fig4_episode"]

_LABEL = {"halves": "paper (half sums + peak angle)", "ml": "ML filter (all counts)"}
_COLOR = {"halves": "tab:blue", "ml": "tab:red"}
#: The paper's printed optimum for D = 1 (Sec. IV, Fig. 4), [G, R, n, r_scan, k3].
PAPER_THETA = (22.565, 1200.0, 15, 971.9, 62.19)
#: numbers printed in the paper's text (Sec. IV), for the comparison plot
PAPER_MEAN_T = {1: 26.0, 2: 26.0, 3: 26.0, 4: 26.0, 5: 26.0, 10: 1.36}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _rows(rows: Sequence[dict[str, Any]], estimator: str) -> list[dict[str, Any]]:
    return sorted((r for r in rows if r["estimator"] == estimator), key=lambda r: r["D"])


def fig5(rows: Sequence[dict[str, Any]], estimator: str, path: str | Path,
         hist_d: Sequence[float] = (5.0, 7.0, 9.0), title: str = "") -> Path:
    """Fig. 5 (a)-(f) for one estimator."""
    plt = _plt()
    rs = _rows(rows, estimator)
    d = np.array([r["D"] for r in rs])
    fig, ax = plt.subplots(2, 3, figsize=(14, 8))
    a = ax[0, 0]
    mean = np.array([r["mean_T_s"] for r in rs])
    lo = np.array([r["mean_T_low_s"] for r in rs])
    hi = np.array([r["mean_T_high_s"] for r in rs])
    a.errorbar(d, mean, yerr=[mean - lo, hi - mean], fmt="o-", capsize=3, label="mean T (95 % CI)")
    a.plot(d, [r["tau_s"] for r in rs], "k--", label="τ = R²/6D")
    a.set_yscale("log")
    a.set_xlabel("D [µm²/s]")
    a.set_ylabel("tracking time [s]")
    a.set_title("(a) mean tracking time")
    a.legend(fontsize=8)
    a = ax[0, 1]
    shown = [r for r in rs if any(np.isclose(r["D"], h) for h in hist_d)] or rs[-3:]
    width = 0.8 / max(1, len(shown))
    for i, r in enumerate(shown):
        edges = r["hist_edges_s"]
        labels = ["0–τ"] + [f"{edges[j]:.3g}–{edges[j + 1]:.3g}" if j > 1 else f"τ–{edges[2]:g}"
                            for j in range(1, len(edges) - 1)]
        x = np.arange(len(r["hist_counts"]))
        a.bar(x + (i - (len(shown) - 1) / 2) * width, r["hist_counts"], width,
              label=f"D = {r['D']:g}")
    if shown:
        a.set_xticks(np.arange(len(labels)))
        a.set_xticklabels(labels, rotation=30, fontsize=8)
        a.legend(fontsize=8)
    else:
        a.text(0.5, 0.5, f"no D in {list(hist_d)} evaluated", ha="center",
               transform=a.transAxes)
    a.set_xlabel("tracking time [s]")
    a.set_ylabel("runs")
    a.set_title("(b) tracking-time histograms")
    a = ax[0, 2]
    a.plot(d, [r["tau_s"] for r in rs], "o-", color="k")
    a.set_xlabel("D [µm²/s]")
    a.set_ylabel("τ [s]")
    a.set_title("(c) first passage time τ")
    a = ax[1, 0]
    a.plot(d, [r["mean_counts_per_scan"] for r in rs], "o-")
    a.set_xlabel("D [µm²/s]")
    a.set_ylabel("counts per scan")
    a.set_title("(d) mean counts per scan C̄")
    a = ax[1, 1]
    a.plot(d, [r["E_xy_nm"] for r in rs], "o-", color="tab:blue", label="E_xy")
    a.plot(d, [r["E_xyz_nm"] for r in rs], "o-", color="tab:purple", label="E_xyz")
    a.set_xlabel("D [µm²/s]")
    a.set_ylabel("error [nm]")
    a.set_title("(e) mean lateral and 3D error")
    a.legend(fontsize=8)
    a = ax[1, 2]
    for key, lab in (("mae_x_nm", "x"), ("mae_y_nm", "y"), ("mae_z_nm", "z")):
        a.plot(d, [r[key] for r in rs], "o-", label=lab)
    a.set_xlabel("D [µm²/s]")
    a.set_ylabel("MAE [nm]")
    a.set_title("(f) mean absolute error per axis")
    a.legend(fontsize=8)
    fig.suptitle(title or f"Fig. 5 reproduction: {_LABEL.get(estimator, estimator)}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path



def _mean_t(rows: Sequence[dict[str, Any]]) -> tuple[np.ndarray, ...]:
    """D, mean T and its 95 % interval (low, high) of result rows, as arrays."""
    return tuple(np.array([r[key] for r in rows])
                 for key in ("D", "mean_T_s", "mean_T_low_s", "mean_T_high_s"))


def fig_compare(rows: Sequence[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Mean T vs D of both estimators with intervals, the CRB loop and the Brownian floor,
    and the budget (C-bar) of each."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(13, 5))
    for est in ("halves", "ml"):
        rs = _rows(rows, est)
        if not rs:
            continue
        d, mean, lo, hi = _mean_t(rs)
        ax[0].errorbar(d, mean, yerr=[mean - lo, hi - mean], fmt="o-", capsize=3,
                       color=_COLOR[est], label=_LABEL[est])
        ax[0].plot(d, [r["crb_loop_mean_T_s"] for r in rs], ":", color=_COLOR[est],
                   label=f"one-scan CRB loop at its Θ ({est})")
        ax[1].plot(d, [r["mean_counts_per_scan"] for r in rs], "o-", color=_COLOR[est],
                   label=_LABEL[est])
    rs = rows[0:0] if not rows else sorted(rows, key=lambda r: r["D"])
    if rs:
        d_all = sorted({r["D"] for r in rs})
        floor = {r["D"]: r["brownian_floor_mean_T_s"] for r in rs}
        ax[0].plot(d_all, [floor[x] for x in d_all], "k--",
                   label="Brownian floor (perfect estimate)")
    pd = sorted(PAPER_MEAN_T)
    ax[0].plot(pd, [PAPER_MEAN_T[x] for x in pd], "ks", mfc="none", label="paper's text")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("D [µm²/s]")
    ax[0].set_ylabel("mean tracking time [s]")
    ax[0].set_title("mean T (95 % CI)")
    ax[0].legend(fontsize=7)
    ax[1].set_xlabel("D [µm²/s]")
    ax[1].set_ylabel("C̄ [counts per scan]")
    ax[1].set_title("photon budget")
    ax[1].legend(fontsize=8)
    fig.suptitle(title or "paper estimator vs ML filter")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def record_fig4_episode(theta: Sequence[float], d: float, estimator: str = "halves",
                        seed: int = 4, duration_s: float = 30.0):
    """One recorded closed-loop episode (core.run_episodes, record=True) at Theta."""
    from dh_tracker_control.core.tracker import ControllerConfig
    from dh_tracker_sim.core.config import MotionConfig

    from ..core.episode import EpisodeConfig, run_episodes
    from ..core.evaluator import theta_to_config

    base = EpisodeConfig(motion=MotionConfig(d), controller=ControllerConfig(estimator=estimator),
                         duration_s=duration_s)
    cfg = theta_to_config(np.asarray(theta, dtype=float), base)
    return cfg, run_episodes(cfg, [seed], record=True, stop_on_loss=True)


def fig4_summary(theta: Sequence[float], d: float, t_max_s: float, n: int, seed_start: int
                 ) -> dict[str, Any]:
    """Fig. 4's numbers over n episodes at Theta (paper's estimator): T, E_xy, E_xyz,
    kcps per lobe, with 95 % intervals of the mean."""
    from dh_tracker_sim.core.config import MotionConfig

    from ..core.episode import EpisodeConfig
    from ..core.evaluator import evaluate_batch
    from .stats import mean_interval

    base = EpisodeConfig(motion=MotionConfig(d), duration_s=t_max_s)
    m = evaluate_batch(np.asarray(theta, dtype=float), base,
                       seed_start + np.arange(n)).metrics
    out: dict[str, Any] = {"theta": list(theta), "D": d, "n": n, "t_max_s": t_max_s}
    for key, values in (("tracking_time_s", m.tracking_time_s),
                        ("E_xy_nm", m.error_xy_nm), ("E_xyz_nm", m.error_xyz_nm),
                        ("signal_kcps_per_lobe", m.signal_kcps_per_lobe),
                        ("count_rate_kcps", m.count_rate_kcps)):
        mean, lo, hi = mean_interval(values[np.isfinite(values)])
        out[key] = {"mean": mean, "low": lo, "high": hi}
    out["full_fraction"] = float(np.mean(~m.lost))
    return out


def fig4(config: Any, batch: Any, path: str | Path, title: str = "") -> Path:
    """Fig. 4: 3D particle and scan-centre trajectories coloured by time, a 0.25 s zoom,
    counts per lobe over time, lateral and axial error over time."""
    plt = _plt()
    tr = batch.trace
    k = int(batch.metrics.tracked_scans[0])
    k = max(k, 2)
    period = config.scan.period_s
    t = np.arange(k) * period
    p = tr.particle_nm[0, :k] * 1e-3
    s = tr.stage_nm[0, :k] * 1e-3
    counts = tr.counts[0, :k]
    # counts per lobe: each scan point goes to the lobe it is nearer (true lobe axis)
    n = config.scan.n_points
    ang = 2 * np.pi * np.arange(n) / n
    dz = tr.particle_nm[0, :k, 2] - tr.stage_nm[0, :k, 2]
    theta_true = -config.psf.rotation_rad_per_nm * dz
    off = tr.particle_nm[0, :k, :2] - tr.stage_nm[0, :k, :2]
    px = config.scan.scan_radius_nm * np.cos(ang)[None, :] - off[:, 0:1]
    py = config.scan.scan_radius_nm * np.sin(ang)[None, :] - off[:, 1:2]
    proj = px * np.cos(theta_true)[:, None] + py * np.sin(theta_true)[:, None]
    lobe1 = np.sum(np.where(proj > 0, counts, 0), axis=1)
    lobe2 = np.sum(np.where(proj <= 0, counts, 0), axis=1)
    win = max(1, int(round(0.05 / period)))      # 50 ms moving average
    kern = np.ones(win) / win
    rate = 1e-3 / period

    norm = np.convolve(np.ones(k), kern, mode="same")

    def smooth(x):
        return np.convolve(x, kern, mode="same") / norm * rate

    err = tr.stage_nm[0, :k] - tr.particle_nm[0, :k]
    fig = plt.figure(figsize=(15, 9))
    ax1 = fig.add_subplot(2, 3, 1, projection="3d")
    stride = max(1, k // 6000)
    sc = ax1.scatter(p[::stride, 0], p[::stride, 1], p[::stride, 2], c=t[::stride], s=1,
                     cmap="viridis")
    ax1.set_title("(a) particle trajectory")
    ax1.set_xlabel("x [µm]")
    ax1.set_ylabel("y [µm]")
    ax1.set_zlabel("z [µm]")
    fig.colorbar(sc, ax=ax1, shrink=0.6, pad=0.15, label="t [s]")
    ax2 = fig.add_subplot(2, 3, 2, projection="3d")
    ax2.scatter(s[::stride, 0], s[::stride, 1], s[::stride, 2], c=t[::stride], s=1,
                cmap="viridis")
    ax2.set_title("(b) scan-centre (stage) trajectory")
    ax2.set_xlabel("x [µm]")
    ax2.set_ylabel("y [µm]")
    ax2.set_zlabel("z [µm]")
    ax3 = fig.add_subplot(2, 3, 3)
    z0 = min(k - 1, int(round(1.0 / period)))
    z1 = min(k, z0 + int(round(0.25 / period)))
    for i, lab in enumerate("xyz"):
        ax3.plot(t[z0:z1], p[z0:z1, i], "-", lw=1, label=f"particle {lab}")
        ax3.plot(t[z0:z1], s[z0:z1, i], "--", lw=1, label=f"scan centre {lab}")
    ax3.set_title("(c) 0.25 s zoom")
    ax3.set_xlabel("t [s]")
    ax3.set_ylabel("position [µm]")
    ax3.legend(fontsize=7, ncol=2)
    ax4 = fig.add_subplot(2, 3, 4)
    ax4.plot(t, smooth(lobe1), lw=0.8, label="lobe 1")
    ax4.plot(t, smooth(lobe2), lw=0.8, label="lobe 2")
    ax4.set_title("(d) counts per lobe, background included (50 ms average)")
    ax4.set_xlabel("t [s]")
    ax4.set_ylabel("kcps")
    ax4.legend(fontsize=8)
    ax5 = fig.add_subplot(2, 3, 5)
    ax5.plot(t, np.hypot(err[:, 0], err[:, 1]), lw=0.3)
    ax5.set_title(f"(e) lateral error, mean {np.mean(np.hypot(err[:, 0], err[:, 1])):.1f} nm")
    ax5.set_xlabel("t [s]")
    ax5.set_ylabel("|e_xy| [nm]")
    ax6 = fig.add_subplot(2, 3, 6)
    ax6.plot(t, err[:, 2], lw=0.3, color="tab:purple")
    ax6.set_title(f"(f) axial error, MAE {np.mean(np.abs(err[:, 2])):.1f} nm")
    ax6.set_xlabel("t [s]")
    ax6.set_ylabel("e_z [nm]")
    m = batch.metrics
    fig.suptitle(title or (f"Fig. 4: D = {config.motion.diffusion_um2_per_s:g} µm²/s, tracked "
                           f"{m.tracking_time_s[0]:.2f} s, E_xy {m.error_xy_nm[0]:.1f} nm, "
                           f"E_xyz {m.error_xyz_nm[0]:.1f} nm, "
                           f"{m.count_rate_kcps[0] / 2:.1f} kcps per lobe with background "
                           f"({m.signal_kcps_per_lobe[0]:.1f} signal)"))
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path





def fig_delay(results: Sequence[tuple[int, Sequence[dict[str, Any]]]], path: str | Path,
              title: str = "") -> Path:
    """Mean T (95 % CI) against D for each estimator and loop delay m: ``results`` holds
    (m, rows of its results.json) pairs; solid lines m = 0, dashed lines m > 0."""
    plt = _plt()
    fig, a = plt.subplots(figsize=(7, 4.5))
    styles = ("o-", "s--", "^:", "d-.")
    for i, (m, rows) in enumerate(results):
        for est in ("halves", "ml"):
            rs = _rows(rows, est)
            if not rs:
                continue
            d, mean, lo, hi = _mean_t(rs)
            a.errorbar(d, mean, yerr=[mean - lo, hi - mean], fmt=styles[i % len(styles)],
                       capsize=3, color=_COLOR[est], label=f"{_LABEL[est]}, m = {m}")
    a.set_yscale("log")
    a.set_xlabel("D [µm²/s]")
    a.set_ylabel("mean tracking time [s]")
    a.legend(fontsize=8)
    a.set_title(title or "Mean tracking time against D, loop delay m = 0 and 1")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dh_tracker_tuning.evaluation.figures OUT.png m0/results.json m1/...``:
    the delay figure from evaluate's results (each file's loop delay from its options)."""
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(description="mean T against D per loop delay")
    parser.add_argument("out", help="PNG to write")
    parser.add_argument("results", nargs="+", help="results.json files of evaluate")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    pairs = []
    for f in args.results:
        try:
            data = json.loads(Path(f).read_text())
            pairs.append((int(data["options"].get("delay_scans", 0)), data["results"]))
        except (OSError, ValueError, KeyError, TypeError) as error:
            print(f"figures: {f}: not an evaluate results.json ({error})", file=sys.stderr)
            return 2
    print(fig_delay(pairs, args.out, args.title))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

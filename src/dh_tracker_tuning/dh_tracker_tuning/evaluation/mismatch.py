"""How much the ML filter's advantage depends on knowing the PSF: a model-mismatch study.

The ML filter (``estimator: ml``) assumes a DH-PSF model (G, lobe distance, sigma_DH,
k_theta, N_B) and a motion model (D). On an instrument these come from a calibration that
is never exact. This study evaluates the filter, at a fixed Theta (from a results.json),
with each model quantity in turn multiplied by a factor while the simulated instrument keeps
the true value, and compares its mean T with the paper's estimator (which uses no model)
at the same D from the same results.json.

    evaluate_mismatch --params-file results.json \\
        --diffusions 7,10 --n-trajectories 200 --out mismatch

writes ``mismatch.json`` (every row, every run's T), ``mismatch.csv`` and ``mismatch.png``
(mean T against the factor, one panel per quantity, the paper estimator dashed).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .pipeline import (
    EvaluateOptions,
    OptionError,
    evaluate_one,
    read_params_file,
    theta_from_params_file,
)

__all__ = ["QUANTITIES", "main", "mismatch_figure", "run_mismatch", "write_tables"]

#: model quantity -> (index in ml_model_scale, label, default factors)
QUANTITIES: dict[str, tuple[int, str, tuple[float, ...]]] = {
    "peak": (0, "G (peak counts)", (0.5, 0.75, 1.0, 1.5, 2.0)),
    "lobe_radius": (1, "lobe distance", (0.8, 0.9, 1.0, 1.1, 1.2)),
    "sigma": (2, "lobe width sigma_DH", (0.8, 0.9, 1.0, 1.1, 1.2)),
    "rotation": (3, "k_theta (rotation per z)", (0.8, 0.9, 1.0, 1.1, 1.2)),
    "diffusion": (4, "D of the motion model", (0.25, 0.5, 1.0, 2.0, 4.0)),
    "background": (5, "N_B (background)", (0.5, 1.0, 2.0, 4.0)),
}

_ROW_FIELDS = ("mean_T_s", "mean_T_low_s", "mean_T_high_s", "median_T_s", "full_fraction",
               "mean_counts_per_scan", "E_xy_nm", "E_xyz_nm", "tracking_time_s")


def run_mismatch(params_file: str, diffusions: Sequence[float], quantities: Sequence[str],
                 n_trajectories: int = 200, t_max_s: float = 30.0, workers: int = 1,
                 on_row: Callable[[dict[str, Any], list[dict[str, Any]]], Any] | None = None
                 ) -> list[dict[str, Any]]:
    """One row per (D, quantity, factor); factor 1 is evaluated once per D and shared.
    ``on_row(row, rows_so_far)`` after each row (the CLI writes its files there)."""
    unknown = [q for q in quantities if q not in QUANTITIES]
    if unknown:
        raise OptionError(f"quantities = {unknown} is invalid; expected some of "
                          f"{sorted(QUANTITIES)}")
    base = EvaluateOptions(out="", diffusions=tuple(diffusions), n_trajectories=n_trajectories,
                           t_max_s=t_max_s, estimators=("ml",), params_file=params_file,
                           match_budget=False, workers=workers)
    base.check()
    from ..core.parallel import make_executor

    rows: list[dict[str, Any]] = []
    with make_executor("serial", workers=workers) as executor:
        for d in diffusions:
            theta_from_params_file(base, "ml", d)           # a clear error if the file lacks it
            calibrated: dict[str, Any] | None = None
            for q in quantities:
                index, _, factors = QUANTITIES[q]
                for f in factors:
                    if f == 1.0 and calibrated is not None:
                        row = dict(calibrated, quantity=q)
                    else:
                        scale = [1.0] * 6
                        scale[index] = f
                        opts = dataclasses.replace(base, ml_model_scale=tuple(scale))
                        t0 = time.monotonic()
                        # params_file gives Theta: evaluate_one tunes nothing, writes nothing
                        full = evaluate_one(opts, "ml", d, Path(), None, executor)
                        row = {"D": float(d), "quantity": q, "factor": f,
                               "theta": full["theta"], "seconds": time.monotonic() - t0,
                               **{k: full[k] for k in _ROW_FIELDS}}
                        if f == 1.0:
                            calibrated = row
                    rows.append(row)
                    if on_row is not None:
                        on_row(row, rows)
    return rows


def _paper_rows(params_file: str) -> dict[float, dict[str, Any]]:
    data = read_params_file(params_file)
    return {float(r["D"]): r for r in data.get("results", []) if r["estimator"] == "halves"}


def mismatch_figure(rows: Sequence[dict[str, Any]], paper: dict[float, dict[str, Any]],
                    path: str | Path, title: str = "") -> Path:
    """Mean T (95 % CI) against the factor, one panel per quantity, one line per D; the
    paper estimator's mean T at that D dashed (it uses no model)."""
    from .figures import _plt

    plt = _plt()
    quantities = [q for q in QUANTITIES if any(r["quantity"] == q for r in rows)]
    ds = sorted({r["D"] for r in rows})
    cols = min(3, len(quantities))
    nrows = (len(quantities) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, q in zip(axes.flat, quantities, strict=False):
        for c, d in zip(colors, ds, strict=False):
            sel = sorted((r for r in rows if r["quantity"] == q and r["D"] == d),
                         key=lambda r: r["factor"])
            f = [r["factor"] for r in sel]
            m = [r["mean_T_s"] for r in sel]
            lo = [r["mean_T_s"] - r["mean_T_low_s"] for r in sel]
            hi = [r["mean_T_high_s"] - r["mean_T_s"] for r in sel]
            ax.errorbar(f, m, yerr=[lo, hi], marker="o", color=c, capsize=3,
                        label=f"ML filter, D = {d:g}")
            if d in paper:
                ax.axhline(paper[d]["mean_T_s"], color=c, ls="--", lw=1,
                           label=f"paper estimator, D = {d:g}")
        ax.axvline(1.0, color="0.6", lw=0.8)
        ax.set_xscale("log")
        ax.set_xticks(sorted({r["factor"] for r in rows if r["quantity"] == q}))
        ax.get_xaxis().set_major_formatter(plt.matplotlib.ticker.FormatStrFormatter("%g"))
        ax.minorticks_off()
        ax.set_yscale("log")
        ax.set_xlabel(f"assumed / true {QUANTITIES[q][1]}")
        ax.set_ylabel("mean tracking time T (s)")
        ax.grid(alpha=0.3, which="both")
    for ax in list(axes.flat)[len(quantities):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_tables(out: Path, rows: Sequence[dict[str, Any]], params_file: str
                 ) -> list[Path]:
    """mismatch.json (every row, every run's T) and mismatch.csv."""
    out.mkdir(parents=True, exist_ok=True)
    jpath, cpath = out / "mismatch.json", out / "mismatch.csv"
    jpath.write_text(json.dumps({"params_file": params_file, "rows": list(rows)}, indent=1))
    with cpath.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["D", "quantity", "factor", *_ROW_FIELDS[:-1]])
        for r in rows:
            w.writerow([r["D"], r["quantity"], r["factor"], *(r[k] for k in _ROW_FIELDS[:-1])])
    return [jpath, cpath]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mismatch", description=__doc__.split("\n\n")[0])
    p.add_argument("--params-file", required=True,
                   help="results.json with the ml (and halves) rows at these D")
    p.add_argument("--diffusions", default="7,10", help="comma-separated D, um^2/s")
    p.add_argument("--quantities", default=",".join(QUANTITIES),
                   help=f"model quantities to perturb: {','.join(QUANTITIES)}")
    p.add_argument("--n-trajectories", type=int, default=200)
    p.add_argument("--t-max-s", type=float, default=30.0)
    p.add_argument("--workers", type=int, default=1, help="numba threads")
    p.add_argument("--out", default="mismatch", help="output folder")
    args = p.parse_args(argv)
    out = Path(args.out)
    title = f"ML filter with a mis-calibrated model (N = {args.n_trajectories})"
    done: list[dict[str, Any]] = []

    def on_row(row: dict[str, Any], rows: list[dict[str, Any]]) -> None:
        print(f"D={row['D']:g} {row['quantity']} x{row['factor']:g}: mean T "
              f"{row['mean_T_s']:.3f} s [{row['mean_T_low_s']:.3f}, {row['mean_T_high_s']:.3f}]"
              f", C-bar {row['mean_counts_per_scan']:.1f}", file=sys.stderr)
        done[:] = rows
        write_tables(out, rows, args.params_file)     # every finished row is kept

    try:
        ds = tuple(float(x) for x in args.diffusions.split(",") if x.strip())
        qs = tuple(x.strip() for x in args.quantities.split(",") if x.strip())
        run_mismatch(args.params_file, ds, qs, args.n_trajectories, args.t_max_s,
                     args.workers, on_row=on_row)
    except (OptionError, ValueError) as exc:
        print(f"mismatch: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nmismatch: interrupted; the {len(done)} finished rows are in {out}",
              file=sys.stderr)
        if done:
            mismatch_figure(done, _paper_rows(args.params_file), out / "mismatch.png", title)
        return 130
    fig = mismatch_figure(done, _paper_rows(args.params_file), out / "mismatch.png", title)
    print(f"wrote {out / 'mismatch.json'}, {out / 'mismatch.csv'}, {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

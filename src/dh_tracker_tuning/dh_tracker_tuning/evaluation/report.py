"""Markdown tables of a results.json (docs/REPRODUCTION.md is written from them).

    python -m dh_tracker_tuning.evaluation.report evaluation/results.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["comparison_table", "main", "per_d_table"]


def _rows(data: dict[str, Any], est: str) -> dict[float, dict[str, Any]]:
    return {r["D"]: r for r in data["results"] if r["estimator"] == est}


def comparison_table(data: dict[str, Any]) -> str:
    """Mean T of both estimators per D with 95 % intervals, the ratio, C-bar of each."""
    h, m = _rows(data, "halves"), _rows(data, "ml")
    out = ["| D (µm²/s) | paper estimator: mean T (s) [95 % CI] | ML filter: mean T (s) [95 % CI]"
           " | ratio | C̄ paper / ML (counts) | ML / one-scan CRB loop |",
           "|---|---|---|---|---|---|"]
    for d in sorted(set(h) | set(m)):
        a, b = h.get(d), m.get(d)

        def cell(r):
            if r is None:
                return "–"
            return f"{r['mean_T_s']:.3f} [{r['mean_T_low_s']:.3f}, {r['mean_T_high_s']:.3f}]"
        ratio = f"{b['mean_T_s'] / a['mean_T_s']:.1f}×" if a and b and a["mean_T_s"] > 0 else "–"
        counts = (f"{a['mean_counts_per_scan']:.1f} / {b['mean_counts_per_scan']:.1f}"
                  if a and b else "–")
        crb = f"{b['mean_T_s'] / b['crb_loop_mean_T_s']:.2f}" if b else "–"
        out.append(f"| {d:g} | {cell(a)} | {cell(b)} | {ratio} | {counts} | {crb} |")
    return "\n".join(out)


def per_d_table(data: dict[str, Any], est: str) -> str:
    """Every Fig. 5 quantity of one estimator per D."""
    rs = _rows(data, est)
    out = ["| D | Θ = [G, R, n, r_scan, k3] | mean T [95 % CI] | median | std | full 30 s |"
           " histogram (0–τ, τ–5, …, 25–30) | τ (s) | C̄ | kcps/lobe | E_xy | E_xyz |"
           " MAE x / y / z (nm) | CRB x / y / z (nm) | CRB loop T | Brownian floor T |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in sorted(rs):
        r = rs[d]
        th = ", ".join(f"{v:.4g}" for v in r["theta"])
        out.append(
            f"| {d:g} | [{th}] | {r['mean_T_s']:.3f} [{r['mean_T_low_s']:.3f}, "
            f"{r['mean_T_high_s']:.3f}] | {r['median_T_s']:.3f} | {r['std_T_s']:.2f} | "
            f"{r['full_fraction'] * r['n']:.0f}/{r['n']} | "
            f"{' '.join(str(c) for c in r['hist_counts'])} | {r['tau_s']:.4f} | "
            f"{r['mean_counts_per_scan']:.1f} | {r['signal_kcps_per_lobe']:.1f} | "
            f"{r['E_xy_nm']:.1f} | {r['E_xyz_nm']:.1f} | {r['mae_x_nm']:.1f} / "
            f"{r['mae_y_nm']:.1f} / {r['mae_z_nm']:.1f} | "
            f"{' / '.join(f'{c:.1f}' for c in r['crb_nm'])} | {r['crb_loop_mean_T_s']:.2f} | "
            f"{r['brownian_floor_mean_T_s']:.2f} |")
    return "\n".join(out)


def timing_table(data: dict[str, Any]) -> str:
    out = ["| estimator | D | tune (s) | budget match (s) | evaluate (s) |",
           "|---|---|---|---|---|"]
    for r in sorted(data["results"], key=lambda r: (r["estimator"], r["D"])):
        s = r["seconds"]
        out.append(f"| {r['estimator']} | {r['D']:g} | {s['tune']:.1f} | {s.get('match', 0):.1f}"
                   f" | {s['evaluate']:.1f} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="report", description=__doc__.split("\n\n")[0])
    p.add_argument("results", help="results.json written by evaluate")
    args = p.parse_args(argv)
    try:
        data = json.loads(Path(args.results).read_text())
        tables = ["## Comparison\n\n" + comparison_table(data) + "\n"]
        tables += [f"## {est}\n\n" + per_d_table(data, est) + "\n" for est in ("halves", "ml")]
        tables.append("## Wall time per (estimator, D)\n\n" + timing_table(data))
    except OSError as exc:
        print(f"report: results = {args.results!r} cannot be read ({exc.strerror}); expected "
              "the results.json an evaluate run wrote", file=sys.stderr)
        return 2
    except (ValueError, KeyError, TypeError) as exc:
        print(f"report: results = {args.results!r} is not an evaluate results.json "
              f"({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    print("\n".join(tables))
    return 0


if __name__ == "__main__":
    sys.exit(main())

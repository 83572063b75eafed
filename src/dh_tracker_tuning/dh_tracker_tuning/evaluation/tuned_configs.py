"""Params files of evaluate's tuned Theta, for the graph: config/tuned/<est>_m<m>_d<D>.yaml.

    python -m dh_tracker_tuning.evaluation.tuned_configs OUT/results.json config/tuned

One file per (estimator, D) row of a results.json: the instrument's Theta (G, lobe
distance, scan points, scan radius: tune.tuned_parameters), the tracker's gains, and for
the paper's estimator at m > 0 its delay-compensated command (a = |K| J), for the ML filter
its model (G, lobe distance, sigma, N_B as the instrument's) and ``estimator: ml``. The
loop delay and D themselves are not in the file: the graph sets them
(graph_description.selection_files) and picks the file by them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["main", "tuned_params_of_row"]


def tuned_params_of_row(row: dict[str, Any], options: dict[str, Any]) -> dict[str, dict]:
    """``{node: {parameter: value}}`` of one results.json row."""
    from ..tune import tuned_parameters
    from .pipeline import EvaluateOptions, _base

    known = {k: v for k, v in options.items() if k in EvaluateOptions.__dataclass_fields__}
    for key in ("diffusions", "estimators", "drift_nm_per_s", "ml_model_scale"):
        if key in known:
            known[key] = tuple(known[key])
    opts = EvaluateOptions(**known)
    base = _base(float(row["D"]), opts, row["estimator"], opts.t_max_s)
    params = tuned_parameters(row["theta"], base, "swapped")
    for key in ("diffusion_um2_per_s", "rate_hz"):
        params["instrument"].pop(key)         # the graph's choice, not the tuning's
    tracker = params["tracker"]
    if row["estimator"] == "ml":
        inst = params["instrument"]
        tracker.update(estimator="ml", ml_peak_counts=inst["peak_counts"],
                       ml_lobe_radius_nm=inst["lobe_radius_nm"],
                       ml_lobe_sigma_nm=inst["lobe_sigma_nm"],
                       ml_background_counts=inst["background_counts"],
                       ml_velocity_gain=float(opts.ml_velocity_gain))
    else:
        tracker["estimator"] = "halves"
    return params


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", help="results.json of evaluate")
    parser.add_argument("out_dir", help="folder for the params files")
    args = parser.parse_args(argv)
    import yaml

    try:
        data = json.loads(Path(args.results).read_text())
        rows, options = data["results"], data["options"]
    except (OSError, ValueError, KeyError) as error:
        print(f"tuned_configs: {args.results}: not an evaluate results.json ({error})",
              file=sys.stderr)
        return 2
    m = int(options.get("delay_scans", 0))
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for row in rows:
        path = out / f"{row['estimator']}_m{m}_d{float(row['D']):g}.yaml"
        params = tuned_params_of_row(row, options)
        budget = data.get("budget", {}).get("name", "?")
        given = options.get("params_file") or ""
        case = f"loop delay m = {m}, D = {float(row['D']):g} um^2/s"
        result = (f"mean T {row['mean_T_s']:.3f} s over {row['n']} trajectories of "
                  f"{options['t_max_s']:g} s\n")
        if given:       # evaluated, not tuned, in that run: say where Theta came from
            header = (f"# {row['estimator']} Theta given to evaluate (--params-file "
                      f"{Path(given).name}; not tuned in that run), evaluated at {case}: "
                      + result)
        else:
            header = f"# {row['estimator']} tuned by evaluate (budget {budget}, {case}): " + result
        path.write_text(header + yaml.safe_dump(
            {node: {"ros__parameters": p} for node, p in params.items()}, sort_keys=True))
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

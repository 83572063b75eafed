"""evaluate: the paper's Fig. 4 / Fig. 5 pipeline in one command.

    evaluate --out evaluation --budget quick --diffusions 1,5,10 --n-trajectories 100

Per D: tune Theta (Algorithm 1 on episode bags, written under OUT/episodes when
``--episodes`` is not given) for each estimator, then evaluate N fresh trajectories; writes
OUT/results.json, OUT/results.csv, OUT/fig5_<estimator>.png, OUT/fig5_compare.png and
OUT/fig4.png (when ``--fig4-d`` is among the D values). Ctrl-C keeps the checkpoints; the
same command resumes to the identical result. Bad options exit 2 with one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from .pipeline import BUDGETS, EvaluateOptions, OptionError, run_evaluation

__all__ = ["main", "make_figures"]


def _floats(text: str, name: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise OptionError(f"{name} = {text!r} is invalid; expected comma-separated numbers"
                          ) from None


def _parser() -> argparse.ArgumentParser:
    d = EvaluateOptions()
    p = argparse.ArgumentParser(prog="evaluate", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default=d.out, help="output folder")
    p.add_argument("--diffusions", default=",".join(f"{x:g}" for x in d.diffusions),
                   help="D values, um^2/s, comma-separated")
    p.add_argument("--n-trajectories", type=int, default=d.n_trajectories,
                   help="fresh trajectories per D")
    p.add_argument("--t-max-s", type=float, default=d.t_max_s, help="evaluation length, s")
    p.add_argument("--gamma-nm", type=float, default=d.gamma_nm, help="loss threshold, nm")
    p.add_argument("--budget", default=d.budget, help=f"tuning budget: {sorted(BUDGETS)}")
    p.add_argument("--max-iter", type=int, default=d.max_iter,
                   help="PSO iterations at most, in place of the budget's (0: the budget's)")
    p.add_argument("--estimators", default=",".join(d.estimators),
                   help="estimator-controllers: halves (paper), ml")
    p.add_argument("--episodes", default=d.episodes,
                   help="folder with d_<D>um2_per_s/ training bags (default: written to "
                   "OUT/episodes)")
    p.add_argument("--params-file", default=d.params_file,
                   help="results.json or JSON {estimator: {D: Theta}}: skip tuning")
    p.add_argument("--start-params-file", default=d.start_params_file,
                   help="results.json or JSON {estimator: {D: Theta}}: tune, with this Theta "
                   "in the first swarm (e.g. the optimum at another loop delay)")
    p.add_argument("--trajectories", default=d.trajectories,
                   help="brownian, drift, confined, or a .npy (N,K,3) / .csv "
                   "(traj,x_nm,y_nm,z_nm) file")
    p.add_argument("--drift-nm-per-s", default=",".join(f"{x:g}" for x in d.drift_nm_per_s),
                   help="drift velocity of --trajectories drift, nm/s per axis")
    p.add_argument("--trap-radius-nm", type=float, default=d.trap_radius_nm,
                   help="stationary std of --trajectories confined, nm")
    p.add_argument("--no-match-budget", action="store_true",
                   help="do not rescale the ml estimator's G to the paper estimator's C-bar")
    p.add_argument("--ml-velocity-gain", type=float, default=d.ml_velocity_gain,
                   help="drift integral gain of the ml estimator")
    p.add_argument("--ml-model-scale", default=",".join(f"{x:g}" for x in d.ml_model_scale),
                   help="the ML filter's model errors: factors on G, lobe distance, sigma, "
                        "k_theta, D, N_B (1 = calibrated; a model-mismatch study)")
    p.add_argument("--delay-scans", type=int, default=d.delay_scans,
                   help="the loop's delay m: the command answering scan k acts on scan "
                        "k + 1 + m (tuned and evaluated for it; the paper's estimator with its "
                        "delay-compensated command)")
    p.add_argument("--alpha", type=float, default=d.alpha, help="J weight of C-bar, s/count")
    p.add_argument("--lambda-std", type=float, default=d.lambda_std, help="J weight of Std(T)")
    p.add_argument("--eval-seed-start", type=int, default=d.eval_seed_start,
                   help="first evaluation seed (training 0.., validation 1e6.., matching 3e6..)")
    p.add_argument("--pso-seed", type=int, default=d.pso_seed, help="PSO seed")
    p.add_argument("--executor", default=d.executor, help="serial, process or dask")
    p.add_argument("--workers", type=int, default=d.workers,
                   help="processes (process) or numba threads (serial)")
    p.add_argument("--dask-scheduler-address", default=d.dask_scheduler_address,
                   help="tcp://HOST:8786 for --executor dask")
    p.add_argument("--fig4-d", type=float, default=d.fig4_d, help="D of the Fig. 4 episode")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


class _Bars:
    """tqdm bars: overall (estimator, D) pairs and the current pair's phase."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.enabled = enabled
        if enabled:
            from tqdm import tqdm
            self._tqdm = tqdm
            self.overall = tqdm(total=total, desc="overall", unit="D", position=0,
                                dynamic_ncols=True, file=sys.stderr)
        self.bar: Any = None

    def start(self, label: str, total: int) -> None:
        if self.enabled:
            self.bar = self._tqdm(total=1, desc=label, unit="it", position=1, leave=False,
                                  dynamic_ncols=True, file=sys.stderr)

    def update(self, phase: str, i: int, n: int) -> None:
        if self.bar is not None:
            if self.bar.total != n:
                self.bar.total = n
            self.bar.n = min(i, n)
            self.bar.set_postfix_str(phase)
            self.bar.refresh()

    def done(self) -> None:
        if self.enabled:
            if self.bar is not None:
                self.bar.close()
            self.overall.update(1)

    def close(self) -> None:
        if self.enabled:
            self.overall.close()


def _theta_source(options: EvaluateOptions) -> str:
    """Where the figures' Theta came from, for their titles."""
    if options.params_file:
        return f"Θ from {Path(options.params_file).name}"
    cap = f", ≤ {options.max_iter} PSO iterations" if options.max_iter else ""
    return f"budget '{options.budget}'{cap}"


def make_figures(out: str | Path, rows: list[dict[str, Any]], options: EvaluateOptions
                 ) -> list[Path]:
    """fig5_<estimator>.png, fig5_compare.png and fig4.png from the rows."""
    from . import figures

    out = Path(out)
    made = []
    source = _theta_source(options)
    for est in options.estimators:
        if any(r["estimator"] == est for r in rows):
            made.append(figures.fig5(rows, est, out / f"fig5_{est}.png",
                                     title=f"Fig. 5, {figures._LABEL[est]}: {source}, "
                                           f"N = {options.n_trajectories}"))
    made.append(figures.fig_compare(rows, out / "fig5_compare.png",
                                    title=f"paper estimator vs ML filter ({source}, "
                                          f"N = {options.n_trajectories})"))
    if any(abs(r["D"] - options.fig4_d) < 1e-9 for r in rows):
        # Fig. 4 is the paper's printed Theta (Sec. IV), with the paper's estimator.
        cfg, batch = figures.record_fig4_episode(figures.PAPER_THETA, options.fig4_d,
                                                 duration_s=options.t_max_s)
        made.append(figures.fig4(cfg, batch, out / "fig4.png"))
        summary = figures.fig4_summary(figures.PAPER_THETA, options.fig4_d, options.t_max_s,
                                       options.n_trajectories, options.eval_seed_start)
        (out / "fig4.json").write_text(json.dumps(summary, indent=1))
    return made


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        options = EvaluateOptions(
            out=args.out, diffusions=_floats(args.diffusions, "diffusions"),
            n_trajectories=args.n_trajectories, t_max_s=args.t_max_s, gamma_nm=args.gamma_nm,
            budget=args.budget, max_iter=args.max_iter,
            estimators=tuple(x.strip() for x in args.estimators.split(",") if x.strip()),
            episodes=args.episodes, params_file=args.params_file,
            start_params_file=args.start_params_file,
            trajectories=args.trajectories,
            drift_nm_per_s=_floats(args.drift_nm_per_s, "drift_nm_per_s"),  # type: ignore
            trap_radius_nm=args.trap_radius_nm, match_budget=not args.no_match_budget,
            alpha=args.alpha, lambda_std=args.lambda_std,
            eval_seed_start=args.eval_seed_start, pso_seed=args.pso_seed,
            ml_velocity_gain=args.ml_velocity_gain,
            ml_model_scale=_floats(args.ml_model_scale, "ml_model_scale"),
            delay_scans=args.delay_scans, executor=args.executor,
            workers=args.workers, dask_scheduler_address=args.dask_scheduler_address,
            fig4_d=args.fig4_d)
        if len(options.drift_nm_per_s) != 3:
            raise OptionError(f"drift_nm_per_s = {args.drift_nm_per_s!r} is invalid; expected "
                              "three numbers (x, y, z nm/s)")
        options.check()
    except (OptionError, ValueError) as exc:
        print(f"evaluate: {exc}", file=sys.stderr)
        return 2
    print("evaluate: " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(options).items()),
          file=sys.stderr)
    bars = _Bars(len(options.diffusions) * len(options.estimators), not args.no_progress)
    try:
        rows = run_evaluation(options, progress=bars)
    except KeyboardInterrupt:
        bars.close()
        print(f"\nevaluate: interrupted; checkpoints kept in {options.out}/checkpoints "
              "(the same command resumes)", file=sys.stderr)
        return 130
    except (OptionError, ValueError) as exc:
        bars.close()
        print(f"evaluate: {exc}", file=sys.stderr)
        return 2
    bars.close()
    figs = make_figures(options.out, rows, options)
    print(f"{'estimator':>9} {'D':>5} {'mean T [s]':>10} {'95% CI':>17} {'C-bar':>7} "
          f"{'E_xyz':>7} {'tau':>6}")
    for r in rows:
        print(f"{r['estimator']:>9} {r['D']:5g} {r['mean_T_s']:10.3f} "
              f"[{r['mean_T_low_s']:7.3f},{r['mean_T_high_s']:7.3f}] "
              f"{r['mean_counts_per_scan']:7.1f} {r['E_xyz_nm']:7.1f} {r['tau_s']:6.3f}")
    print(f"wrote {options.out}/results.json, results.csv, " + ", ".join(p.name for p in figs))
    return 0


if __name__ == "__main__":
    sys.exit(main())

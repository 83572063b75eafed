"""Wall time of the Fig. 5 pipeline (evaluate) at the paper's budget, extrapolated from
measured costs: per D and estimator, the tuning (PSO iterations at swarm 64 on 20 x 9 s
episodes, refinement, validation) and the evaluation (500 trajectories of 30 s).

Measured per (estimator, D):
* ``iter_early_s``: PSO iterations of tune() from its first swarm (timed between callbacks);
* ``iter_late_s``: one evaluation of 64 copies of the tuned Theta on the 20 episodes (what an
  iteration costs once the swarm has converged there: every candidate tracks as Theta*);
* ``validation_s``: tune()'s validation (100 episodes of t_val);
* ``eval_per_traj_s``: evaluate_batch of ``--n-eval`` trajectories of 30 s at Theta*.

Extrapolated (``paper_*``): tuning = 150 x (early + late) / 2 + 200 refinement evaluations x
late / 64 + validation (one attempt; each restart adds as much again), evaluation = 500 x
per trajectory; D values between the measured ones are interpolated linearly.

    python bench/bench_evaluate.py --params-file evaluation/results.json [--out FILE]

Results go to ``--out`` (default: a new build/bench/evaluate_<time>.json; the committed
figures are bench/results/evaluate.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from benchlib import PAPER_OPTIMUM, ROOT, load, out_path, parser, use_source_tree

use_source_tree()

from dh_tracker_control.core.tracker import ControllerConfig  # noqa: E402
from dh_tracker_sim.core.config import MotionConfig  # noqa: E402
from dh_tracker_tuning.core import EpisodeConfig  # noqa: E402
from dh_tracker_tuning.core.algorithm1 import TuneConfig, tune  # noqa: E402
from dh_tracker_tuning.core.evaluator import evaluate_batch  # noqa: E402
from dh_tracker_tuning.core.recorded import RecordedEpisodes  # noqa: E402


def _theta(params_file: str, estimator: str, d: float) -> np.ndarray:
    if params_file:
        data = json.loads(Path(params_file).read_text())
        for r in data["results"]:
            if r["estimator"] == estimator and abs(r["D"] - d) < 1e-9:
                return np.array(r["theta"], dtype=float)
        near = sorted((abs(r["D"] - d), r["theta"]) for r in data["results"]
                      if r["estimator"] == estimator)
        if near:
            return np.array(near[0][1], dtype=float)
    return PAPER_OPTIMUM.copy()


def measure(estimator: str, d: float, args: argparse.Namespace) -> dict:
    base = EpisodeConfig(motion=MotionConfig(d), duration_s=9.0,
                         controller=ControllerConfig(estimator=estimator))
    train = RecordedEpisodes.simulate(np.arange(20), d, 18000)
    theta = _theta(args.params_file, estimator, d)
    stamps: list[float] = []
    cfg = TuneConfig(swarm_size=64, max_iter=args.iterations, refine=False, max_restarts=0,
                     alpha=1e-4)
    if estimator == "ml":
        cfg = dataclasses.replace(cfg, bounds=cfg.bounds[:4] + ((62.19, 62.2),))

    def cb(p) -> None:
        stamps.append((p.phase, time.perf_counter()))

    t0 = time.perf_counter()
    tune(base, cfg, train=train, callback=cb)
    pso = [t for ph, t in stamps if ph == "PSO"]
    done = next(t for ph, t in stamps if ph == "VALIDATE")
    early = float(np.mean(np.diff([t0] + pso)))
    validation = done - pso[-1]
    t1 = time.perf_counter()
    evaluate_batch(np.tile(theta, (64, 1)), base, train.seeds, train.trajectories_nm)
    late = time.perf_counter() - t1
    ev_base = dataclasses.replace(base, duration_s=30.0)
    t2 = time.perf_counter()
    ev = evaluate_batch(theta, ev_base, 2_000_000 + np.arange(args.n_eval))
    per_traj = (time.perf_counter() - t2) / args.n_eval
    paper_tune = 150 * (early + late) / 2 + 200 * late / 64 + validation
    return {"estimator": estimator, "D": d, "theta": theta.tolist(), "iter_early_s": early,
            "iter_late_s": late, "validation_s": validation, "eval_per_traj_s": per_traj,
            "eval_mean_T_s": float(ev.metrics.tracking_time_s.mean()),
            "paper_tune_s": paper_tune, "paper_eval_s": 500 * per_traj}


def main() -> None:
    p = parser(__doc__.split("\n\n")[0], "evaluate")
    p.add_argument("--diffusions", default="1,4,7,10", help="D values measured, um^2/s")
    p.add_argument("--estimators", default="halves,ml", help="estimators measured")
    p.add_argument("--iterations", type=int, default=2, help="PSO iterations timed")
    p.add_argument("--n-eval", type=int, default=40, help="evaluation trajectories timed")
    p.add_argument("--params-file", default="", help="results.json with tuned Theta per D "
                   "(default: the paper's D = 1 optimum everywhere)")
    p.add_argument("--threads", type=int, default=1, help="numba threads")
    args = p.parse_args()
    args.out = out_path(args, "evaluate")
    import numba
    numba.set_num_threads(args.threads)
    print("bench_evaluate: " + ", ".join(f"{k}={v}" for k, v in vars(args).items()))
    before = load()
    rows = []
    ds = [float(x) for x in args.diffusions.split(",")]
    for est in args.estimators.split(","):
        for d in ds:
            r = measure(est, d, args)
            rows.append(r)
            print(f"{est:>6} D={d:4g}: iteration {r['iter_early_s']:7.2f} s early, "
                  f"{r['iter_late_s']:7.2f} s converged; validation {r['validation_s']:6.1f} s;"
                  f" {r['eval_per_traj_s'] * 1e3:7.1f} ms per trajectory -> paper budget "
                  f"tune {r['paper_tune_s'] / 60:6.1f} min, eval {r['paper_eval_s'] / 60:5.1f} min",
                  flush=True)
    total = {}
    for est in args.estimators.split(","):
        mine = [r for r in rows if r["estimator"] == est]
        xs = [r["D"] for r in mine]
        tune_all = np.interp(np.arange(1, 11), xs, [r["paper_tune_s"] for r in mine])
        eval_all = np.interp(np.arange(1, 11), xs, [r["paper_eval_s"] for r in mine])
        total[est] = {"tune_s_per_D": tune_all.tolist(), "eval_s_per_D": eval_all.tolist(),
                      "total_s": float(tune_all.sum() + eval_all.sum())}
        print(f"{est}: D = 1..10 at the paper's budget: tuning {tune_all.sum() / 3600:.2f} h, "
              f"evaluation {eval_all.sum() / 3600:.2f} h (threads {args.threads})")
    grand = sum(t["total_s"] for t in total.values())
    print(f"whole Fig. 5 pipeline (both estimators): {grand / 3600:.2f} h; load before "
          f"{before}, after {load()}")
    out = Path(args.out)
    if not out.is_absolute():
        out = ROOT / out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"args": vars(args), "load_before": before, "load_after": load(),
                               "rows": rows, "extrapolated": total, "total_s": grand},
                              indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

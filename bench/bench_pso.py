"""Wall time of the paper-scale PSO (not a test; prints and writes numbers).

    python bench/bench_pso.py [--max-iter 3] [--diffusion 1.0] [--threads 2]

Runs the PSO stage of :func:`~dh_tracker_tuning.core.algorithm1.tune` (Algorithm 1, step A) at
the paper's scale with :class:`~dh_tracker_tuning.core.algorithm1.TuneConfig`'s defaults: swarm
64, S_opt = 20 training episodes of 9 s at 2 kHz (18,000 scans, trajectories computed once
as ``tune`` does), the objective -J on :func:`~dh_tracker_tuning.core.evaluator.
evaluate_batch`, up to ``max_iter`` iterations of :func:`~dh_tracker_tuning.core.pso.
minimize_pso` (which stops earlier when the velocities collapse).

Per iteration it records the wall time, the photon samples and row-scans simulated and the
load average. Since the cost of an iteration grows as the swarm converges on parameters
that track (rows are no longer lost early), it also times one ``converged`` swarm: 64
vectors around the paper's optimum (3 % of the bound widths), nearly every row tracking all
9 s, the most expensive iteration a run converging there meets. The full run's wall time
is then bracketed: ``max_iter_full`` (150) times the measured mean iteration (a lower
bound when only the first iterations ran) and times the converged swarm's cost.

``--time-limit-s`` stops the PSO after the iteration that passes the limit (the
extrapolation then adds the remaining iterations at the pace of the last ten). The results
file (``--out``; default: a new build/bench/pso_<time>.json, the committed figures are
bench/results/pso.json and pso_full.json) is rewritten after every iteration, so an interrupted run
leaves the iterations so far.
"""

from __future__ import annotations

import json
import os
import platform
import time

import numpy as np
from benchlib import PAPER_OPTIMUM, load, out_path, parser, use_source_tree

use_source_tree()

from dh_tracker_sim.core import MotionConfig  # noqa: E402
from dh_tracker_sim.core.physics import brownian_trajectory_nm  # noqa: E402
from dh_tracker_tuning.core import EpisodeConfig, n_scans  # noqa: E402
from dh_tracker_tuning.core.algorithm1 import TuneConfig, objective_j  # noqa: E402
from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch  # noqa: E402
from dh_tracker_tuning.core.pso import minimize_pso  # noqa: E402


def main() -> None:
    p = parser(__doc__.split("\n\n")[0], "pso")
    p.add_argument("--diffusion", type=float, default=1.0, help="D, um^2/s")
    p.add_argument("--max-iter", type=int, default=3, help="PSO iterations to run")
    p.add_argument("--backend", default="auto", help="evaluator backend")
    p.add_argument("--threads", type=int, default=None, help="numba threads (None: all)")
    p.add_argument("--time-limit-s", type=float, default=None,
                   help="stop the PSO after the iteration that passes this wall time")
    p.add_argument("--no-converged", action="store_true",
                   help="skip timing the converged swarm")
    args = p.parse_args()
    args.out = out_path(args, "pso")

    cfg = TuneConfig()
    base = EpisodeConfig(duration_s=9.0,
                         motion=MotionConfig(diffusion_um2_per_s=args.diffusion))
    steps = n_scans(base)
    seeds = cfg.train_seeds
    start = time.perf_counter()
    traj = brownian_trajectory_nm(seeds, steps, args.diffusion, base.scan.period_s)
    trajectories_s = time.perf_counter() - start
    kwargs = {"geometry_reading": cfg.geometry_reading, "backend": args.backend,
              "threads": args.threads}
    start = time.perf_counter()
    evaluate_batch(PAPER_OPTIMUM, EpisodeConfig(duration_s=0.001), [0], **kwargs)
    first_call_s = time.perf_counter() - start

    results: dict = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpus": os.cpu_count(), "load_average_start": load()},
        "config": {"diffusion_um2_per_s": args.diffusion, "swarm_size": cfg.swarm_size,
                   "n_train_episodes": cfg.n_train_episodes, "duration_s": base.duration_s,
                   "scans_per_episode": steps, "max_iter_full": cfg.max_iter,
                   "max_iter_run": args.max_iter, "backend": args.backend,
                   "threads": args.threads, "velocity_tol": cfg.velocity_tol},
        "trajectories_s": trajectories_s, "first_call_s": first_call_s, "iterations": [],
    }

    def write() -> None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2) + "\n")

    work = {"photon_samples": 0, "scan_steps": 0, "wall_s": 0.0}

    def neg_j(theta: np.ndarray) -> np.ndarray:    # as tune's objective
        t0 = time.perf_counter()
        ev = evaluate_batch(theta, base, seeds, traj, **kwargs)
        work["wall_s"] += time.perf_counter() - t0
        work["photon_samples"] += ev.photon_samples
        work["scan_steps"] += ev.scan_steps
        return -objective_j(ev.grid("tracking_time_s"), ev.grid("mean_counts_per_scan"),
                            cfg.alpha, cfg.lambda_std, cfg.std_ddof)

    last = {"t": time.perf_counter()}

    def callback(info) -> None:
        now = time.perf_counter()
        row = {"iteration": int(info.nit), "wall_s": now - last["t"],
               "evaluator_wall_s": work["wall_s"], "photon_samples": work["photon_samples"],
               "scan_steps": work["scan_steps"],
               "photon_samples_per_s": work["photon_samples"] / work["wall_s"],
               "best_j": float(-info.fun), "max_velocity": float(info.max_velocity),
               "mean_n_points": float(np.mean(info.positions[:, 2])), "load": load()}
        results["iterations"].append(row)
        last["t"] = now
        work.update(photon_samples=0, scan_steps=0, wall_s=0.0)
        print(f"iteration {row['iteration']:3d}: {row['wall_s']:7.2f} s, "
              f"{row['photon_samples'] / 1e6:8.1f} M samples "
              f"({row['photon_samples_per_s'] / 1e6:.1f} M/s), mean n {row['mean_n_points']:.1f}, "
              f"best J {row['best_j']:.4f}, max |v| {row['max_velocity']:.2g}, "
              f"load {row['load'][0]:.2f}", flush=True)
        write()
        return args.time_limit_s is not None and now - t_start > args.time_limit_s

    low = np.array([b[0] for b in cfg.bounds])
    high = np.array([b[1] for b in cfg.bounds])
    base_theta = np.clip(config_to_theta(base, cfg.geometry_reading), low, high)
    start = t_start = time.perf_counter()
    last["t"] = start
    pso = minimize_pso(
        neg_j, cfg.bounds, integrality=cfg.integrality, swarm_size=cfg.swarm_size,
        max_iter=args.max_iter, rng=np.random.default_rng([cfg.pso_seed, 0]),
        callback=callback, inertia=cfg.inertia, cognitive=cfg.cognitive, social=cfg.social,
        max_velocity=cfg.max_velocity, velocity_tol=cfg.velocity_tol,
        x0=base_theta if cfg.seed_swarm_with_base else None)
    pso_wall = time.perf_counter() - start
    its = results["iterations"]
    mean_iter = float(np.mean([r["wall_s"] for r in its]))
    results["pso"] = {"wall_s": pso_wall, "nit": int(pso.nit), "message": str(pso.message),
                      "stopped_by_velocity_collapse": bool(pso.success),
                      "x": [float(v) for v in pso.x], "j": float(-pso.fun),
                      "mean_iteration_s": mean_iter}
    print(f"PSO: {pso.nit} iterations in {pso_wall:.1f} s ({pso.message}); mean "
          f"{mean_iter:.2f} s per iteration")

    full = cfg.max_iter
    extrapolation = {"iterations": full, "from_mean_iteration_s": mean_iter * full}
    if len(its) < full and not pso.success:
        # The measured iterations plus the rest at the pace of the last ten.
        recent = float(np.mean([r["wall_s"] for r in its[-10:]]))
        extrapolation["measured_plus_recent_pace_s"] = (
            sum(r["wall_s"] for r in its) + recent * (full - len(its)))
    if not args.no_converged:
        rng = np.random.default_rng(0)
        theta = np.clip(PAPER_OPTIMUM + (high - low) * rng.normal(0.0, 0.03, (64, 5)),
                        low, high)
        theta[:, 2] = np.round(theta[:, 2])
        before = load()
        t0 = time.perf_counter()
        ev = evaluate_batch(theta, base, seeds, traj, **kwargs)
        wall = time.perf_counter() - t0
        results["converged_swarm"] = {
            "wall_s": wall, "photon_samples": ev.photon_samples, "scan_steps": ev.scan_steps,
            "photon_samples_per_s": ev.photon_samples / wall,
            "scan_steps_per_s": ev.scan_steps / wall,
            "mean_tracking_time_s": float(ev.metrics.tracking_time_s.mean()),
            "mean_n_points": float(theta[:, 2].mean()),
            "load_before": before, "load_after": load()}
        extrapolation["from_converged_iteration_s"] = wall * full
        print(f"converged swarm (64 x 20 x 9 s, mean T {ev.metrics.tracking_time_s.mean():.2f}"
              f" s, mean n {theta[:, 2].mean():.1f}): {wall:.2f} s, "
              f"{ev.photon_samples / wall / 1e6:.1f} M samples/s, "
              f"{ev.scan_steps / wall / 1e3:.0f} k row-scans/s")
    results["extrapolation_full_run_s"] = extrapolation
    results["machine"]["load_average_end"] = load()
    print(f"full run ({full} iterations): " + ", ".join(
        f"{k} {v / 60:.1f} min" for k, v in extrapolation.items() if k != "iterations"))
    write()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Per-scan cost of the ML estimator-controller: the node's path (core.ml_tracker.SingleScanMl,
numpy per scan) and the fused evaluator's kernel, beside the paper's estimator.

    python bench/bench_ml_scan.py [--out FILE]   (default: a new build/bench/ml_scan_<time>.json;
                                                 the committed figures: bench/results/ml_scan.json)

Target: <= 100 us per scan in the node at 2 kHz.
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
from benchlib import load, out_path, parser, use_source_tree

use_source_tree()

from dh_tracker_control.core.ml_tracker import MlSettings, PsfModel, SingleScanMl  # noqa: E402
from dh_tracker_control.core.tracker import SingleScanEstimator  # noqa: E402
from dh_tracker_sim.core.config import MotionConfig  # noqa: E402
from dh_tracker_tuning.core import EpisodeConfig  # noqa: E402
from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch  # noqa: E402


def node_cost_us(n: int, scans: int, iterations: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    angles = (2 * np.pi * np.arange(n) / n).tolist()
    ml = SingleScanMl(PsfModel(), MlSettings(iterations=iterations))
    halves = SingleScanEstimator()
    counts = rng.poisson(5.0, (scans, n)).tolist()
    centre = [0.0, 0.0, 0.0]
    out = {}
    for name, fn in (("ml", lambda c: ml.command_nm(centre, c, angles, 1200.0)),
                     ("halves", lambda c: halves.command_nm(centre, halves.estimate(c, angles),
                                                            [2.0, 2.0, -62.19]))):
        for c in counts[:200]:
            fn(c)
        samples = np.empty(scans)
        for i, c in enumerate(counts):
            t0 = time.perf_counter()
            fn(c)
            samples[i] = time.perf_counter() - t0
        out[name] = {"mean_us": float(samples.mean() * 1e6),
                     "p50_us": float(np.median(samples) * 1e6),
                     "p99_us": float(np.quantile(samples, 0.99) * 1e6)}
    return out


def kernel_cost_us(n: int) -> dict[str, float]:
    base = EpisodeConfig(duration_s=5.0, motion=MotionConfig(1.0))
    theta = config_to_theta(base)
    theta[2] = n
    out = {}
    for est in ("halves", "ml"):
        b = dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                     estimator=est))
        evaluate_batch(theta, b, np.arange(2), threads=1)
        t0 = time.perf_counter()
        ev = evaluate_batch(theta, b, np.arange(16), threads=1)
        out[est] = (time.perf_counter() - t0) / ev.scan_steps * 1e6
    return out


def main() -> None:
    p = parser(__doc__.split("\n\n")[0], "ml_scan")
    p.add_argument("--scans", type=int, default=5000, help="scans timed per case")
    p.add_argument("--iterations", type=int, default=3, help="Fisher-scoring steps per scan")
    args = p.parse_args()
    args.out = out_path(args, "ml_scan")
    print(f"bench_ml_scan: out={args.out} scans={args.scans} iterations={args.iterations}")
    before = load()
    res = {"load_before": before, "iterations": args.iterations, "cases": {}}
    for n in (15, 40, 70):
        node = node_cost_us(n, args.scans, args.iterations)
        kern = kernel_cost_us(n)
        res["cases"][str(n)] = {"node": node, "fused_kernel_us_per_scan": kern}
        print(f"n = {n:2d}: node ml {node['ml']['mean_us']:6.1f} us (p99 "
              f"{node['ml']['p99_us']:6.1f}), halves {node['halves']['mean_us']:5.1f} us; "
              f"fused kernel ml {kern['ml']:.2f} us, halves {kern['halves']:.2f} us per scan")
    res["load_after"] = load()
    print(f"load before {before}, after {res['load_after']}")
    args.out.write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Throughput of the batch evaluator (not a test; prints and writes numbers).

    PYTHONPATH=src/dh_tracker_sim:src/dh_tracker_control python bench/bench_evaluator.py

Measured side by side in one run, on two swarms of P parameter vectors x E episodes:

* ``random``: Theta uniform in the paper's bounds (an early PSO iteration: most rows are
  lost within tens of ms);
* ``tracking``: the paper's optimum with G and n varied (a late iteration: most rows track
  for the whole episode, the expensive case).

For each: the evaluator (numpy sampler, and numba sampler when installed), the
straightforward loop (``run_episodes`` called once per parameter row with the E seeds), and
the metrics compared for identity. Then a microbenchmark of the per-sample arithmetic floor
(two exponentials and one Poisson draw per scan point, plain numpy, on arrays of one
evaluator scan's size and of 1e6) and an extrapolation to the paper's PSO (64 particles x
150 iterations x 20 episodes x 9 s). Results go to bench/results/evaluator.json.

Throughput counts the useful work: photon samples = sum over simulated (row, scan) of the
row's n, scan-steps = simulated (row, scan) pairs, both from the evaluator (the per-row
loop keeps simulating lost rows until its whole batch is lost, so it does more work for the
same metrics; it is timed on the same numerator).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for sub in ("src/dh_tracker_sim", "src/dh_tracker_control"):
    if str(ROOT / sub) not in sys.path:
        sys.path.insert(0, str(ROOT / sub))

from dh_tracker_control.core import EpisodeConfig, run_episodes  # noqa: E402
from dh_tracker_control.core.evaluator import (  # noqa: E402
    HAVE_NUMBA,
    evaluate_batch,
    masked_scan_rates,
    scan_tables,
    theta_to_config,
)
from dh_tracker_control.core.pso import PAPER_BOUNDS  # noqa: E402
from dh_tracker_sim.core import MotionConfig  # noqa: E402
from dh_tracker_sim.core.physics import poisson_inverse  # noqa: E402

PAPER_OPTIMUM = np.array([22.565, 1200.0, 15, 971.9, 62.19])


def swarms(n_params: int, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    low, high = np.array(PAPER_BOUNDS).T
    random = low + (high - low) * rng.random((n_params, 5))
    random[:, 2] = np.round(random[:, 2])
    tracking = np.tile(PAPER_OPTIMUM, (n_params, 1))
    tracking[:, 0] = np.linspace(15.0, 100.0, n_params)
    tracking[:, 2] = 15 + np.arange(n_params) % 50
    return {"random": random, "tracking": tracking}


def timed(fn, repeat: int = 1):
    best, out = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def identical(ev, refs) -> bool:
    e = ev.n_episodes
    for p, ref in enumerate(refs):
        for f in dataclasses.fields(ref):
            got = getattr(ev.metrics, f.name)[p * e:(p + 1) * e]
            if not np.array_equal(got, getattr(ref, f.name), equal_nan=True):
                return False
    return True


def bench_swarm(name: str, theta: np.ndarray, base: EpisodeConfig, seeds: np.ndarray,
                loop: bool) -> dict:
    out: dict = {"n_params": int(theta.shape[0]), "n_episodes": int(seeds.size),
                 "duration_s": base.duration_s}
    backends = ["numpy"] + (["numba"] if HAVE_NUMBA else [])
    evs = {}
    for backend in backends:
        wall, ev = timed(lambda b=backend: evaluate_batch(theta, base, seeds, backend=b))
        evs[backend] = ev
        out[f"evaluator_{backend}"] = {
            "wall_s": wall,
            "photon_samples_per_s": ev.photon_samples / wall,
            "scan_steps_per_s": ev.scan_steps / wall,
        }
    ev = evs["numpy"]
    out["photon_samples"] = ev.photon_samples
    out["scan_steps"] = ev.scan_steps
    out["scans_run"] = ev.scans_run
    out["mean_tracking_time_s"] = float(ev.metrics.tracking_time_s.mean())
    out["backends_identical"] = all(
        np.array_equal(getattr(evs[b].metrics, f.name), getattr(ev.metrics, f.name),
                       equal_nan=True)
        for b in backends for f in dataclasses.fields(ev.metrics))
    if loop:
        wall, refs = timed(lambda: [run_episodes(theta_to_config(row, base), seeds).metrics
                                    for row in theta])
        out["per_row_loop"] = {
            "wall_s": wall,
            "photon_samples_per_s": ev.photon_samples / wall,
            "scan_steps_per_s": ev.scan_steps / wall,
        }
        out["loop_identical"] = identical(ev, refs)
        for backend in backends:
            out[f"speedup_{backend}_vs_loop"] = wall / out[f"evaluator_{backend}"]["wall_s"]
    print(f"[{name}] P={theta.shape[0]} E={seeds.size} {base.duration_s} s: "
          f"{ev.photon_samples:.3g} samples, {ev.scan_steps:.3g} row-scans, mean T "
          f"{out['mean_tracking_time_s']:.3f} s")
    for key in [k for k in out if k.startswith(("evaluator_", "per_row_loop"))]:
        r = out[key]
        print(f"   {key:18s} {r['wall_s']:7.2f} s  {r['photon_samples_per_s'] / 1e6:7.2f} "
              f"Msamples/s  {r['scan_steps_per_s'] / 1e3:8.1f} k row-scans/s")
    for key in [k for k in out if k.startswith("speedup")]:
        print(f"   {key}: {out[key]:.1f}x")
    if loop:
        print(f"   identical to the loop: {out['loop_identical']}, backends identical: "
              f"{out['backends_identical']}")
    return out


def floor_microbench(theta: np.ndarray, base: EpisodeConfig, sizes: list[int]) -> dict:
    """Two exponentials and one Poisson draw per point, plain numpy, realistic rates."""
    rng = np.random.default_rng(0)
    results = {}
    psf = base.psf
    for size in sizes:
        rows = max(1, size // int(theta[:, 2].mean()))
        par = rng.integers(0, theta.shape[0], rows)
        n = theta[par, 2].astype(int)
        tables = scan_tables(n, np.pi / 4)
        off_x = theta[par, 1][:, None] * np.cos(tables.angles_rad)
        off_y = theta[par, 1][:, None] * np.sin(tables.angles_rad)
        centre = rng.normal(0.0, 80.0, (rows, 3))
        particle = rng.normal(0.0, 80.0, (rows, 3))
        # Squared distances to the two lobes, as the evaluator forms them (for the exps).
        rates = masked_scan_rates(centre, off_x, off_y, tables.mask, particle, theta[par, 0],
                                  theta[par, 3], psf.lobe_sigma_nm, psf.rotation_rad_per_nm,
                                  psf.background_counts)[tables.mask]
        d2 = rng.uniform(0.0, 9.0, (2, rates.size))
        u = rng.random(rates.size)
        samples = rates.size

        def floor(d2=d2, rates=rates):
            g = np.exp(-d2[0]) + np.exp(-d2[1])
            return g, rng.poisson(rates)

        repeat = max(3, int(2e6 // samples))
        wall_floor, _ = timed(floor, repeat=repeat)
        wall_inv, _ = timed(lambda rates=rates, u=u: poisson_inverse(rates, u),
                            repeat=max(3, repeat // 4))
        results[str(samples)] = {
            "samples": samples,
            "mean_rate": float(rates.mean()),
            "floor_2exp_poisson_samples_per_s": samples / wall_floor,
            "core_poisson_inverse_samples_per_s": samples / wall_inv,
        }
        print(f"[floor] {samples:8d} samples (mean rate {rates.mean():.2f}): 2 exp + "
              f"Generator.poisson {samples / wall_floor / 1e6:7.1f} Msamples/s; core "
              f"poisson_inverse {samples / wall_inv / 1e6:6.1f} Msamples/s")
    return results


def paper_scale(theta: np.ndarray, base: EpisodeConfig, duration_s: float) -> dict:
    """Cost per scan at the paper's batch (64 x 20 rows, all tracking) -> PSO wall time."""
    seeds = np.arange(20)
    probe = dataclasses.replace(base, duration_s=duration_s)
    out = {}
    backends = ["numpy"] + (["numba"] if HAVE_NUMBA else [])
    iterations, steps = 150, round(9.0 * base.scan.rate_hz)
    for backend in backends:
        wall, ev = timed(lambda b=backend: evaluate_batch(theta, probe, seeds, backend=b))
        per_scan = wall / ev.scans_run
        alive_fraction = ev.scan_steps / (ev.scans_run * theta.shape[0] * seeds.size)
        total = per_scan * steps * iterations
        out[backend] = {
            "probe_scans": ev.scans_run, "probe_wall_s": wall, "wall_per_scan_s": per_scan,
            "alive_fraction_in_probe": alive_fraction,
            "photon_samples_per_s": ev.photon_samples / wall,
            "pso_upper_bound_s": total, "pso_upper_bound_h": total / 3600.0,
        }
        print(f"[paper scale, {backend}] B=1280 rows: {per_scan * 1e3:.2f} ms per scan "
              f"({ev.photon_samples / wall / 1e6:.1f} Msamples/s) -> 150 iterations x 18000 "
              f"scans, every row tracking: {total / 3600:.1f} h (upper bound)")
        # The refinement evaluates one Theta on the 20 episodes per call (B = 20 rows).
        wall1, ev1 = timed(lambda b=backend: evaluate_batch(theta[:1], probe, seeds, backend=b))
        per_fev = wall1 / ev1.scans_run * steps
        out[backend].update({"refine_wall_per_scan_s": wall1 / ev1.scans_run,
                             "refine_per_evaluation_s": per_fev,
                             "refine_200_evaluations_s": 200 * per_fev})
        print(f"[paper scale, {backend}] refinement, B=20 rows: "
              f"{wall1 / ev1.scans_run * 1e3:.2f} ms per scan -> {per_fev:.1f} s per "
              f"evaluation, {200 * per_fev / 60:.0f} min for 200 evaluations")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--params", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--duration-s", type=float, default=0.5)
    parser.add_argument("--diffusion", type=float, default=1.0)
    parser.add_argument("--no-loop", action="store_true", help="skip the per-row loop")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/evaluator.json")
    args = parser.parse_args()

    base = EpisodeConfig(duration_s=args.duration_s,
                         motion=MotionConfig(diffusion_um2_per_s=args.diffusion))
    seeds = np.arange(args.episodes)
    if HAVE_NUMBA:      # compile the sampler outside the timings
        start = time.perf_counter()
        evaluate_batch(PAPER_OPTIMUM, dataclasses.replace(base, duration_s=0.001), [0],
                       backend="numba")
        print(f"numba compile: {time.perf_counter() - start:.2f} s")
    results = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "numba": _numba_version(), "cpu": _cpu_name(),
                    "cpus": os.cpu_count(), "load_average_start": os.getloadavg()},
        "config": {"diffusion_um2_per_s": args.diffusion, "rate_hz": base.scan.rate_hz},
    }
    sw = swarms(args.params)
    for name, theta in sw.items():
        results[name] = bench_swarm(name, theta, base, seeds, loop=not args.no_loop)
    one_scan = args.params * args.episodes * int(sw["tracking"][:, 2].mean())
    results["floor"] = floor_microbench(sw["tracking"], base, [one_scan, 1_000_000])
    results["paper_scale"] = paper_scale(swarms(64)["tracking"], base, 0.05)
    results["machine"]["load_average_end"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


def _numba_version() -> str | None:
    try:
        import numba
    except ImportError:
        return None
    return numba.__version__


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    main()

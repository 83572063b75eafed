"""Throughput of the batch evaluator's backends (not a test; prints and writes numbers).

    python bench/bench_evaluator.py [--loop] [--out FILE]   (the cores from src/; no build)

Measured side by side in one run, on the same swarms of P parameter vectors x E episodes
(D = 1 um^2/s by default):

* ``random``: Theta uniform in the paper's bounds (an early PSO iteration: most rows are
  lost within tens of ms);
* ``tracking``: the paper's optimum with G and n varied (a late iteration: most rows track
  for the whole episode, the expensive case);
* ``tracked_only``: the tracking swarm's rows that track the whole episode (no early exit
  at all: the kernel's pure per-scan speed).

For each swarm: (a) the straightforward baselines, ``run_episodes`` once per parameter
row with the E seeds (``per_row_loop``) and the vectorised numpy batch loop
(``evaluator_numpy``); (b) the numpy loop with the numba Poisson sampler
(``evaluator_numba``); (c, d) the fused kernel with 1 and 2 threads (``fused_1t``,
``fused_2t``); all checked to give identical metrics. (e) the arithmetic floor: a compiled
loop doing exactly two exponentials and one inverse-CDF Poisson draw (with its
exp(-lambda)) per point, single thread, over the rates the swarm's episodes meet (taken from
recorded episodes of a subset of its rows) and the same number of samples.

Throughput counts the useful work, the same numerator for every backend: photon samples =
sum over simulated (row, scan) of the row's n, scan steps = simulated (row, scan) pairs,
both as the evaluator's early exit counts them (the per-row loop keeps simulating lost rows
until its whole batch is lost, so it does more work for the same metrics).

The variants (a: numpy, b, c, d, e) are timed round-robin ``--rounds`` times and the best
time of each is kept, so load from other processes hits them alike; the per-row loop runs
once, and only with ``--loop`` (it takes minutes even at ``--episodes 4 --duration-s 1``).
Results go to ``--out`` (default: a new build/bench/evaluator_<time>.json; the committed
figures are bench/results/evaluator.json, made with ``--loop``), with the range of the 1-minute load
average (/proc/loadavg) around each variant's timings: the machine may be shared, compare
only numbers of one run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from benchlib import PAPER_OPTIMUM, load, out_path, parser, use_source_tree

use_source_tree()

from dh_tracker_sim.core import MotionConfig  # noqa: E402
from dh_tracker_sim.core.instrument import expected_scan_counts  # noqa: E402
from dh_tracker_tuning.core import EpisodeConfig, run_episodes  # noqa: E402
from dh_tracker_tuning.core.algorithm1 import PAPER_BOUNDS  # noqa: E402
from dh_tracker_tuning.core.evaluator import (  # noqa: E402
    HAVE_NUMBA,
    evaluate_batch,
    theta_to_config,
)


def swarms(n_params: int, seed: int = 1) -> dict[str, np.ndarray]:
    """The ``random`` and ``tracking`` swarms, ``(P, 5)`` each."""
    rng = np.random.default_rng(seed)
    low, high = np.array(PAPER_BOUNDS).T
    random = low + (high - low) * rng.random((n_params, 5))
    random[:, 2] = np.round(random[:, 2])
    tracking = np.tile(PAPER_OPTIMUM, (n_params, 1))
    tracking[:, 0] = np.linspace(15.0, 100.0, n_params)
    tracking[:, 2] = 15 + np.arange(n_params) % 50
    return {"random": random, "tracking": tracking}


def timed(fn, repeat: int = 1):
    """Best wall time of ``repeat`` calls, the last result, and the load around them."""
    before = load()
    best, out = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out, {"load_before": before, "load_after": load()}


def metrics_equal(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name), equal_nan=True)
               for f in dataclasses.fields(a))


def loop_equal(ev, refs) -> bool:
    e = ev.n_episodes
    for p, ref in enumerate(refs):
        for f in dataclasses.fields(ref):
            got = getattr(ev.metrics, f.name)[p * e:(p + 1) * e]
            if not np.array_equal(got, getattr(ref, f.name), equal_nan=True):
                return False
    return True


# ------------------------------------------------------------------------------ floor
_FLOOR = None


def _floor_kernel():
    """Two exps + one inverse-CDF Poisson draw per point, compiled, one thread."""
    global _FLOOR
    if _FLOOR is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def floor(arg0, arg1, lam, u, out):
            acc = 0.0
            for i in range(lam.size):
                acc += np.exp(arg0[i]) + np.exp(arg1[i])
                rate = lam[i]
                limit = int(rate + 12.0 * np.sqrt(rate) + 20.0)
                p = np.exp(-rate)
                cdf = p
                k = 0
                while u[i] > cdf and k < limit:
                    k += 1
                    p = p * (rate / k)
                    cdf = cdf + p
                out[i] = k
            return acc

        _FLOOR = floor
    return _FLOOR


def episode_rates(theta: np.ndarray, base: EpisodeConfig, seeds: np.ndarray,
                  rows: int = 8) -> np.ndarray:
    """The rates I + N_B of every simulated scan point of ``rows`` spread parameter rows
    (recorded episodes up to and including each loss)."""
    out = []
    for p in np.linspace(0, theta.shape[0] - 1, rows).round().astype(int):
        config = theta_to_config(theta[p], base)
        batch = run_episodes(config, seeds, record=True)
        tr = batch.trace
        for e in range(seeds.size):
            k = min(int(batch.metrics.tracked_scans[e]) + 1, tr.stage_nm.shape[1])
            out.append(expected_scan_counts(tr.stage_nm[e, :k], tr.particle_nm[e, :k],
                                            config.psf, config.scan).reshape(-1))
    return np.concatenate(out)


def floor_call(rates: np.ndarray, samples: int):
    """A call of the floor kernel on ``samples`` rates drawn from ``rates``."""
    rng = np.random.default_rng(0)
    lam = rng.choice(rates, samples)
    # Exponent arguments -d^2 / (2 sigma^2) of the two lobes; exp's cost does not depend
    # on the value in this range.
    arg0, arg1 = -rng.uniform(0.0, 20.0, (2, samples))
    u = rng.random(samples)
    out = np.empty(samples, dtype=np.int64)
    kernel = _floor_kernel()
    kernel(arg0[:10], arg1[:10], lam[:10], u[:10], out[:10])     # compile outside timing

    def call():
        return kernel(arg0, arg1, lam, u, out)

    call.mean_rate = float(lam.mean())
    return call


# ------------------------------------------------------------------------------ swarms
def bench_swarm(name: str, theta: np.ndarray, base: EpisodeConfig, seeds: np.ndarray,
                loop: bool, rounds: int) -> dict:
    """Every variant timed ``rounds`` times, round-robin (best of the rounds, so load from
    other processes hits all variants alike), the per-row loop once."""
    out: dict = {"n_params": int(theta.shape[0]), "n_episodes": int(seeds.size),
                 "duration_s": base.duration_s, "rounds": rounds}
    variants = {"evaluator_numpy": ("numpy", None)}
    if HAVE_NUMBA:
        variants.update(evaluator_numba=("numba", None), fused_1t=("fused", 1),
                        fused_2t=("fused", min(2, _max_threads())))
    calls = {key: (lambda b=b, t=t: evaluate_batch(theta, base, seeds, backend=b, threads=t))
             for key, (b, t) in variants.items()}
    evs = {key: fn() for key, fn in calls.items()}        # also compiles the floor below
    ev = evs["evaluator_numpy"]
    if HAVE_NUMBA:
        calls["floor"] = floor_call(episode_rates(theta, base, seeds), ev.photon_samples)
    best = {key: np.inf for key in calls}
    loads = {key: [] for key in calls}
    for _ in range(rounds):
        for key, fn in calls.items():
            wall, _, ld = timed(fn)
            best[key] = min(best[key], wall)
            loads[key] += [ld["load_before"][0], ld["load_after"][0]]
    for key, wall in best.items():
        out[key] = {"wall_s": wall, "photon_samples_per_s": ev.photon_samples / wall,
                    "load_1min_min_max": [min(loads[key]), max(loads[key])]}
        if key in variants:
            out[key].update(scan_steps_per_s=ev.scan_steps / wall, threads=variants[key][1])
    out.update(photon_samples=ev.photon_samples, scan_steps=ev.scan_steps,
               scans_run=ev.scans_run,
               mean_tracking_time_s=float(ev.metrics.tracking_time_s.mean()))
    if "floor" in out:
        out["floor"]["mean_rate"] = calls["floor"].mean_rate
    out["backends_identical"] = all(
        metrics_equal(e.metrics, ev.metrics) and e.photon_samples == ev.photon_samples
        and e.scan_steps == ev.scan_steps for e in evs.values())
    if loop:
        wall, refs, ld = timed(lambda: [run_episodes(theta_to_config(row, base), seeds).metrics
                                        for row in theta])
        out["per_row_loop"] = {"wall_s": wall,
                               "photon_samples_per_s": ev.photon_samples / wall,
                               "scan_steps_per_s": ev.scan_steps / wall,
                               "load_1min_min_max": [ld["load_before"][0],
                                                     ld["load_after"][0]]}
        out["loop_identical"] = loop_equal(ev, refs)
    baselines = ["per_row_loop", "evaluator_numpy", "evaluator_numba"]
    for key in [k for k in variants if k.startswith("fused")]:
        for ref in baselines:
            if ref in out:
                out[f"speedup_{key}_vs_{ref}"] = out[ref]["wall_s"] / out[key]["wall_s"]
        if "floor" in out:
            out[f"{key}_fraction_of_floor"] = (out[key]["photon_samples_per_s"]
                                               / out["floor"]["photon_samples_per_s"])
    _print_swarm(name, out, theta, seeds, base)
    return out


def _print_swarm(name: str, out: dict, theta, seeds, base) -> None:
    print(f"[{name}] P={theta.shape[0]} E={seeds.size} {base.duration_s} s: "
          f"{out['photon_samples']:.3g} samples, {out['scan_steps']:.3g} row-scans, mean T "
          f"{out['mean_tracking_time_s']:.3f} s")
    for key in ("per_row_loop", "evaluator_numpy", "evaluator_numba", "fused_1t", "fused_2t",
                "floor"):
        if key in out:
            r = out[key]
            steps = (f"{r['scan_steps_per_s'] / 1e3:8.1f} k row-scans/s"
                     if "scan_steps_per_s" in r else " " * 21)
            lo, hi = r["load_1min_min_max"]
            print(f"   {key:16s} {r['wall_s']:7.3f} s  {r['photon_samples_per_s'] / 1e6:7.2f} "
                  f"Msamples/s  {steps}  load {lo:.2f}..{hi:.2f}")
    for key in [k for k in out if k.startswith("speedup") or k.endswith("of_floor")]:
        print(f"   {key}: {out[key]:.2f}")
    print(f"   backends identical: {out['backends_identical']}"
          + (f", identical to the loop: {out['loop_identical']}" if "loop_identical" in out
             else ""))


def tracked_only(theta: np.ndarray, base: EpisodeConfig, seeds: np.ndarray) -> np.ndarray:
    """The rows of ``theta`` that track every episode of ``seeds`` to the end."""
    ev = evaluate_batch(theta, base, seeds)
    keep = ~ev.grid("lost").any(axis=1)
    return theta[keep]


def compile_time() -> dict:
    """First-call time of the fused kernel in this process (cache load or compile)."""
    if not HAVE_NUMBA:
        return {}
    start = time.perf_counter()
    evaluate_batch(PAPER_OPTIMUM, EpisodeConfig(duration_s=0.001), [0], backend="fused")
    first = time.perf_counter() - start
    start = time.perf_counter()
    evaluate_batch(PAPER_OPTIMUM, EpisodeConfig(duration_s=0.001), [0], backend="numba")
    numba_first = time.perf_counter() - start
    print(f"first call: fused {first:.2f} s (compile, or load from numba's cache), numba "
          f"sampler {numba_first:.2f} s")
    return {"fused_first_call_s": first, "numba_sampler_first_call_s": numba_first}


def main() -> None:
    p = parser(__doc__.split("\n\n")[0], "evaluator")
    p.add_argument("--params", type=int, default=64, help="parameter vectors P per swarm")
    p.add_argument("--episodes", type=int, default=4, help="episodes E per vector")
    p.add_argument("--duration-s", type=float, default=0.5, help="episode length, s")
    p.add_argument("--diffusion", type=float, default=1.0, help="D, um^2/s")
    p.add_argument("--loop", action="store_true",
                   help="also time the per-row loop baseline (slow: minutes even at "
                        "--episodes 4 --duration-s 1; the committed results include it)")
    p.add_argument("--no-loop", action="store_true",
                   help="(the default now) skip the per-row loop")
    p.add_argument("--rounds", type=int, default=5, help="timing rounds per variant")
    args = p.parse_args()
    args.out = out_path(args, "evaluator")

    base = EpisodeConfig(duration_s=args.duration_s,
                         motion=MotionConfig(diffusion_um2_per_s=args.diffusion))
    seeds = np.arange(args.episodes)
    results = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "numba": _numba_version(), "cpu": _cpu_name(),
                    "cpus": os.cpu_count(), "load_average_start": load()},
        "config": {"diffusion_um2_per_s": args.diffusion, "rate_hz": base.scan.rate_hz,
                   "n_params": args.params, "n_episodes": args.episodes,
                   "duration_s": args.duration_s},
        "first_call": compile_time(),
    }
    sw = swarms(args.params)
    if HAVE_NUMBA:
        sw["tracked_only"] = tracked_only(sw["tracking"], base, seeds)
    for name, theta in sw.items():
        results[name] = bench_swarm(name, theta, base, seeds, loop=args.loop and not args.no_loop,
                                    rounds=args.rounds)
    results["machine"]["load_average_end"] = load()
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


def _max_threads() -> int:
    from dh_tracker_tuning.core.kernels import max_threads
    return max_threads()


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

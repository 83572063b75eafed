"""The paper's Fig. 5 pipeline: per-D tuning on episode bags, then N fresh trajectories.

For each D and each estimator (the paper's ``halves`` first, then ``ml``):

1. training episodes: ``episodes/d_<D>um2_per_s`` bags (written by
   :func:`~dh_tracker_tuning.episode_bags.write_library` when not given), loaded with
   :func:`~dh_tracker_tuning.episode_bags.load_episodes`;
2. Theta tuned by Algorithm 1 (:func:`~dh_tracker_tuning.core.algorithm1.tune`) at the budget's
   size, or taken from a params file;
3. photon budget (``match_budget``, the ml estimator only): G rescaled so that C-bar on
   budget-matching episodes (their own seeds) equals the paper estimator's C-bar at the
   same D (C-bar - n N_B is proportional to G at fixed geometry; three fixed-point steps);
4. evaluation: N trajectories with seeds ``eval_seed_start + [0, N)`` (disjoint from the
   training, validation and matching seeds), t_max, gamma, through
   :func:`~dh_tracker_tuning.core.evaluator.evaluate_batch`;
5. the summary (:mod:`.stats`), the information limit (:mod:`.crb`), and a checkpoint
   ``checkpoints/<estimator>_d<D>.json``; tuning checkpoints go to
   ``checkpoints/tune_<estimator>_d<D>/``. A rerun loads finished (estimator, D) pairs and
   resumes an interrupted tuning: the result is identical.

``results.json`` and ``results.csv`` are rewritten after every finished pair.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dh_tracker_control.core.tracker import ESTIMATORS, ControllerConfig
from dh_tracker_sim.core.config import MotionConfig
from dh_tracker_sim.core.metrics import first_passage_time_s

from ..core.algorithm1 import PAPER_BOUNDS, TuneConfig, tune
from ..core.episode import EpisodeConfig, MlModelScale, n_scans
from ..core.evaluator import THETA_NAMES, evaluate_batch, theta_to_config
from . import crb as _crb
from .stats import summarize_times
from .trajectories import TRAJECTORY_KINDS, load_trajectories, make_trajectories

__all__ = ["BUDGETS", "Budget", "EvaluateOptions", "OptionError", "run_evaluation"]

RESULTS_FORMAT = "dh_tracker.evaluation"


class OptionError(ValueError):
    """A bad option of the evaluation: names it, its value and what was expected."""


@dataclass(frozen=True)
class Budget:
    """Size of the per-D tuning."""

    name: str
    swarm_size: int
    max_iter: int
    n_train_episodes: int
    train_duration_s: float
    n_val_episodes: int
    max_restarts: int
    refine: bool
    refine_maxfev: int


#: ``paper``: Sec. III's settings; ``medium`` and ``quick``: the same algorithm, smaller.
BUDGETS: dict[str, Budget] = {
    "quick": Budget("quick", 8, 4, 4, 2.0, 16, 0, False, 1),
    "medium": Budget("medium", 32, 20, 8, 4.0, 40, 0, True, 24),
    "paper": Budget("paper", 64, 150, 20, 9.0, 100, 3, True, 200),
}

#: k3 is not used by the ml estimator: its bound is pinned (a zero-width box is refused).
_ML_K3_BOUNDS = (62.19, 62.2)


@dataclass(frozen=True)
class EvaluateOptions:
    """Every setting of an evaluation run (the ``evaluate`` command's options)."""

    out: str = "evaluation"
    diffusions: tuple[float, ...] = tuple(float(d) for d in range(1, 11))
    n_trajectories: int = 500
    t_max_s: float = 30.0
    gamma_nm: float = 500.0
    budget: str = "quick"
    max_iter: int = 0             # PSO iterations at most; 0: the budget's
    estimators: tuple[str, ...] = ("halves", "ml")
    episodes: str = ""            # directory with d_<D>um2_per_s/ bag folders; "" = write them
    params_file: str = ""         # results.json or a JSON {estimator: {D: Theta}}: no tuning
    #: the same kinds of file: its Theta starts the tuning (a particle of the first swarm)
    start_params_file: str = ""
    trajectories: str = "brownian"
    drift_nm_per_s: tuple[float, float, float] = (2000.0, 0.0, 500.0)
    trap_radius_nm: float = 300.0
    match_budget: bool = True
    alpha: float = 1e-4           # s/count; docs/REPRODUCTION.md: 0.01 stops tracking at D >= 7
    lambda_std: float = 0.5
    train_seed_start: int = 0
    val_seed_start: int = 1_000_000
    match_seed_start: int = 3_000_000
    eval_seed_start: int = 2_000_000
    pso_seed: int = 0
    ml_velocity_gain: float = 0.0
    #: the ML filter's model errors: factors on (G, lobe distance, sigma, k_theta, D, N_B)
    ml_model_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    #: the loop's delay m (the command answering scan k acts on scan k + 1 + m): tuned and
    #: evaluated for it; the paper's estimator then runs its delay-compensated command
    delay_scans: int = 0
    executor: str = "serial"
    workers: int = 1
    dask_scheduler_address: str = ""
    fig4_d: float = 1.0

    def check(self) -> None:
        """Raise :class:`OptionError` naming the first bad option."""
        if len(self.diffusions) == 0:
            raise OptionError("diffusions = [] is empty; expected at least one D in um^2/s "
                              "(e.g. --diffusions 1,5,10)")
        for d in self.diffusions:
            if not (math.isfinite(d) and 0 < d <= 1000):
                raise OptionError(f"diffusions contains {d!r}; expected D in (0, 1000] um^2/s")
        if len(set(self.diffusions)) != len(self.diffusions):
            raise OptionError(f"diffusions = {list(self.diffusions)} repeats a value; "
                              "expected distinct D")
        if not isinstance(self.n_trajectories, int) or self.n_trajectories < 2:
            raise OptionError(f"n_trajectories = {self.n_trajectories!r} is invalid; expected "
                              "an integer >= 2 (the paper: 500)")
        if not (0 < self.t_max_s <= 1e4):
            raise OptionError(f"t_max_s = {self.t_max_s!r} is invalid; expected (0, 1e4] s")
        if not (0 < self.gamma_nm <= 1e6):
            raise OptionError(f"gamma_nm = {self.gamma_nm!r} is invalid; expected (0, 1e6] nm")
        if self.budget not in BUDGETS:
            raise OptionError(f"budget = {self.budget!r} is invalid; expected one of "
                              f"{sorted(BUDGETS)}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) \
                or self.max_iter < 0:
            raise OptionError(f"max_iter = {self.max_iter!r} is invalid; expected an integer "
                              ">= 1, or 0 for the budget's")
        if not self.estimators or any(e not in ESTIMATORS for e in self.estimators):
            raise OptionError(f"estimators = {list(self.estimators)} is invalid; expected a "
                              f"non-empty list of {ESTIMATORS}")
        if self.trajectories not in TRAJECTORY_KINDS and \
                not self.trajectories.endswith((".npy", ".csv")):
            raise OptionError(f"trajectories = {self.trajectories!r} is invalid; expected one "
                              f"of {TRAJECTORY_KINDS} or a .npy / .csv file")
        if self.executor not in ("serial", "process", "dask"):
            raise OptionError(f"executor = {self.executor!r} is invalid; expected serial, "
                              "process or dask")
        if len(self.ml_model_scale) != 6:
            raise OptionError(f"ml_model_scale = {list(self.ml_model_scale)} is invalid; "
                              "expected 6 factors (G, lobe distance, sigma, k_theta, D, N_B)")
        try:
            MlModelScale(*self.ml_model_scale)
        except ValueError as exc:
            raise OptionError(str(exc)) from None
        if isinstance(self.delay_scans, bool) or not isinstance(self.delay_scans, int) \
                or not 0 <= self.delay_scans <= 10_000:
            raise OptionError(f"delay_scans = {self.delay_scans!r} is invalid; expected an "
                              "integer from 0 to 10000 scans")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise OptionError(f"workers = {self.workers!r} is invalid; expected an integer >= 1")
        if self.episodes and not Path(self.episodes).is_dir():
            raise OptionError(f"episodes = {self.episodes!r} is not a directory; expected the "
                              "folder holding d_<D>um2_per_s/ episode bags")
        if self.params_file and not Path(self.params_file).is_file():
            raise OptionError(f"params_file = {self.params_file!r} does not exist; expected a "
                              "results.json or a JSON {estimator: {D: Theta}}")
        for estimator in self.estimators if self.params_file else ():
            for d in self.diffusions:       # every Theta there and well formed, before any work
                theta_from_params_file(self, estimator, d)
        if self.start_params_file and self.params_file:
            raise OptionError(f"start_params_file = {self.start_params_file!r} with params_file "
                              f"= {self.params_file!r}; expected one: a start for the tuning "
                              "or a Theta that replaces it")
        if self.start_params_file and not Path(self.start_params_file).is_file():
            raise OptionError(f"start_params_file = {self.start_params_file!r} does not exist; "
                              "expected a results.json or a JSON {estimator: {D: Theta}}")
        for estimator in self.estimators if self.start_params_file else ():
            for d in self.diffusions:
                theta_from_file(self.start_params_file, estimator, d, "start_params_file")

    def tuning_budget(self) -> Budget:
        """The budget, with ``max_iter`` in place of its iteration cap when given."""
        b = BUDGETS[self.budget]
        return dataclasses.replace(b, max_iter=self.max_iter) if self.max_iter else b

    def key(self) -> str:
        """Hash of everything a finished (estimator, D) result depends on."""
        fields = dataclasses.asdict(self)
        for name in ("out", "diffusions", "estimators", "executor", "workers",
                     "dask_scheduler_address", "fig4_d"):
            fields.pop(name)
        for name in ("delay_scans", "start_params_file"):
            if not fields[name]:
                fields.pop(name)            # (the keys of results made before they existed)
        return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


def _base(d: float, options: EvaluateOptions, estimator: str, duration_s: float
          ) -> EpisodeConfig:
    return EpisodeConfig(
        motion=MotionConfig(diffusion_um2_per_s=float(d)),
        controller=ControllerConfig(estimator=estimator,
                                    ml_velocity_gain=options.ml_velocity_gain),
        gamma_nm=options.gamma_nm, duration_s=float(duration_s),
        ml_model_scale=MlModelScale(*options.ml_model_scale),
        delay_scans=options.delay_scans,
        delay_compensation=estimator == "halves" and options.delay_scans > 0)


def _tune_config(options: EvaluateOptions, estimator: str) -> TuneConfig:
    b = options.tuning_budget()
    bounds = list(PAPER_BOUNDS)
    if estimator == "ml":
        bounds[4] = _ML_K3_BOUNDS
    return TuneConfig(alpha=options.alpha, lambda_std=options.lambda_std, bounds=tuple(bounds),
                      n_train_episodes=b.n_train_episodes,
                      train_seed_start=options.train_seed_start,
                      n_val_episodes=b.n_val_episodes, val_seed_start=options.val_seed_start,
                      max_restarts=b.max_restarts, swarm_size=b.swarm_size,
                      max_iter=b.max_iter, refine=b.refine, refine_maxfev=b.refine_maxfev,
                      pso_seed=options.pso_seed)


def training_episodes(options: EvaluateOptions, d: float, out: Path):
    """Training episodes of D from bags (writing them first under out/episodes if no
    ``episodes`` folder was given)."""
    from ..episode_bags import library_dir, load_episodes, write_library

    b = options.tuning_budget()
    steps = int(round(b.train_duration_s * 2000.0))
    if options.episodes:
        folder = library_dir(options.episodes, d)
        if not folder.is_dir():
            have = sorted(p.name for p in Path(options.episodes).glob("d_*um2_per_s"))
            raise OptionError(f"diffusions contains D = {d:g} um^2/s but the episodes in "
                              f"{options.episodes!r} were recorded at {have}; expected a "
                              f"folder {folder.name}")
    else:
        folder = library_dir(out / "episodes", d)
        seeds = options.train_seed_start + np.arange(b.n_train_episodes)
        # resume: bags an interrupted run finished are kept, an unfinished one is rewritten
        write_library(out / "episodes", seeds.tolist(), [d], b.train_duration_s,
                      reference_run=False, resume=True)
    train = load_episodes(folder, n_scans=steps)
    if not math.isclose(train.diffusion_um2_per_s, d, rel_tol=1e-9):
        raise OptionError(f"diffusions contains D = {d:g} um^2/s but the bags in {folder} "
                          f"were recorded at D = {train.diffusion_um2_per_s:g}; expected "
                          "episodes of that D")
    if train.n_episodes < 2:
        raise OptionError(f"episodes: {folder} holds {train.n_episodes} episode(s); expected "
                          "at least 2")
    return train


def read_params_file(path: str | Path) -> dict[str, Any]:
    """The JSON object of a params file (a results.json, or {estimator: {D: Theta}}).

    Raises OptionError naming the file when it cannot be read or is not a JSON object.
    """
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise OptionError(f"params_file = {str(path)!r} cannot be read ({exc.strerror}); "
                          "expected a results.json or a JSON {estimator: {D: Theta}}") from None
    except ValueError as exc:
        raise OptionError(f"params_file = {str(path)!r} is not valid JSON ({exc}); expected a "
                          "results.json or a JSON {estimator: {D: Theta}}") from None
    if not isinstance(data, dict):
        raise OptionError(f"params_file = {str(path)!r} holds a JSON {type(data).__name__}; "
                          "expected an object: a results.json or {estimator: {D: Theta}}")
    return data


def theta_from_params_file(options: EvaluateOptions, estimator: str, d: float) -> np.ndarray | None:
    """Theta for (estimator, D) from ``options.params_file``; None without a params file."""
    if not options.params_file:
        return None
    return theta_from_file(options.params_file, estimator, d)


def theta_from_file(path: str, estimator: str, d: float, option: str = "params_file"
                    ) -> np.ndarray:
    """Theta for (estimator, D) from a results.json or a JSON {estimator: {D: Theta}};
    OptionError naming ``option`` and the file when it has none or is malformed."""
    data = read_params_file(path)
    try:
        if data.get("format") == RESULTS_FORMAT:
            pairs = [(row["D"], row["theta"]) for row in data["results"]
                     if row["estimator"] == estimator]
        else:
            pairs = list(data.get(estimator, {}).items())
        for key, theta in pairs:
            if math.isclose(float(key), d):
                theta = np.array(theta, dtype=float)
                if theta.shape != (5,):
                    raise ValueError(f"Theta at D = {d:g} has shape {theta.shape}, not (5,)")
                return theta
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise OptionError(f"{option} = {path!r} is malformed "
                          f"({type(exc).__name__}: {exc}); expected a results.json or a JSON "
                          "{estimator: {D: [G, R, n, r_scan, k3]}}") from None
    raise OptionError(f"{option} = {path!r} has no Theta for estimator "
                      f"{estimator!r} at D = {d:g}; expected one per (estimator, D)")


def _evaluator(options: EvaluateOptions, executor: Any):
    if executor is None:
        return None
    from ..core.parallel import ParallelEvaluator
    return ParallelEvaluator(executor)


def _eval(theta: np.ndarray, base: EpisodeConfig, seeds: np.ndarray, traj, executor: Any):
    if executor is None:
        return evaluate_batch(theta[None, :], base, seeds, traj)
    from ..core.parallel import ParallelEvaluator
    return ParallelEvaluator(executor)(theta[None, :], base, seeds, traj)


def match_photon_budget(theta: np.ndarray, base: EpisodeConfig, target_counts: float,
                        seeds: np.ndarray, executor: Any = None, steps: int = 3
                        ) -> tuple[np.ndarray, float]:
    """Theta with G rescaled so that mean C-bar on ``seeds`` is ``target_counts``.

    C-bar - n N_B is proportional to G at fixed geometry and tracking; the tracking changes
    with G, so the scaling is iterated ``steps`` times. Returns (Theta, C-bar reached).
    """
    theta = np.array(theta, dtype=float)
    nb = base.psf.background_counts * theta[2]
    counts = math.nan
    for _ in range(steps):
        ev = _eval(theta, base, seeds, None, executor)
        counts = float(np.nanmean(ev.metrics.mean_counts_per_scan))
        if not math.isfinite(counts) or counts <= nb:
            break
        theta[0] = float(np.clip(theta[0] * (target_counts - nb) / (counts - nb), 0.5, 300.0))
    ev = _eval(theta, base, seeds, None, executor)
    return theta, float(np.nanmean(ev.metrics.mean_counts_per_scan))


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def evaluate_one(options: EvaluateOptions, estimator: str, d: float, out: Path,
                 reference: dict[str, Any] | None, executor: Any,
                 progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Tune (or read) Theta, match the budget, evaluate N trajectories: one result row."""
    started = time.monotonic()
    b = options.tuning_budget()
    theta = theta_from_params_file(options, estimator, d)
    tuning: dict[str, Any] = {"source": "params_file" if theta is not None else "tune",
                              "budget": options.budget}
    tune_time = 0.0
    if theta is None:
        train = training_episodes(options, d, out)
        base = _base(d, options, estimator, b.train_duration_s)
        if options.start_params_file:   # Algorithm 1 seeds its first swarm with base's Theta
            start = theta_from_file(options.start_params_file, estimator, d, "start_params_file")
            base = theta_to_config(start, base)
            tuning["start"] = start.tolist()
        cfg = _tune_config(options, estimator)

        def cb(p: Any) -> None:
            if progress is not None:
                progress(p.phase, p.iteration, p.max_iter)

        t0 = time.monotonic()
        result = tune(base, cfg, train=train, evaluator=_evaluator(options, executor),
                      checkpoint_dir=out / "checkpoints" / f"tune_{estimator}_d{d:g}",
                      callback=cb)
        tune_time = time.monotonic() - t0
        theta = result.theta.copy()
        tuning.update(j=result.j, rho=result.rho, success=bool(result.success),
                      evaluations=result.evaluations, train_sources=[os.path.relpath(x, out)
                                                                      for x in train.sources[:3]],
                      n_train_episodes=train.n_episodes, theta_tuned=theta.tolist(),
                      attempts=[{"pso_iterations": a.pso.nit, "pso_stop": a.pso.message,
                                 "j": a.j, "rho": a.validation.rho}
                                for a in result.attempts])
    eval_base = _base(d, options, estimator, options.t_max_s)
    period = eval_base.scan.period_s
    matched = None
    match_time = 0.0
    if estimator == "ml" and options.match_budget and reference is not None:
        t0 = time.monotonic()
        match_base = dataclasses.replace(eval_base, duration_s=min(options.t_max_s, 9.0))
        seeds_m = (options.match_seed_start + np.arange(50)).astype(np.uint64)
        theta, reached = match_photon_budget(theta, match_base,
                                             reference["mean_counts_per_scan"], seeds_m,
                                             executor)
        matched = {"target_counts": reference["mean_counts_per_scan"],
                   "reached_counts": reached, "G": float(theta[0])}
        match_time = time.monotonic() - t0
    if progress is not None:
        progress("EVALUATE", 0, 1)
    t0 = time.monotonic()
    seeds = (options.eval_seed_start + np.arange(options.n_trajectories)).astype(np.uint64)
    steps = n_scans(eval_base)
    if options.trajectories.endswith((".npy", ".csv")):
        traj = load_trajectories(options.trajectories, steps)
        if traj.shape[0] < seeds.size:
            raise OptionError(f"trajectories = {options.trajectories!r} holds {traj.shape[0]} "
                              f"trajectories; expected at least n_trajectories = {seeds.size}")
        traj = traj[:seeds.size, :steps]
    else:
        traj = make_trajectories(options.trajectories, seeds, steps, d, period,
                                 velocity_nm_per_s=options.drift_nm_per_s,
                                 trap_radius_nm=options.trap_radius_nm)
    ev = _eval(theta, eval_base, seeds, traj, executor)
    eval_time = time.monotonic() - t0
    m = ev.metrics
    cfg = theta_to_config(theta, eval_base)
    tau = float(first_passage_time_s(cfg.psf.lobe_radius_nm, d))
    summary = summarize_times(m.tracking_time_s, options.t_max_s, tau, period)
    crb_std, crb_cov = _crb.scan_crb_nm(theta, cfg.psf.lobe_sigma_nm,
                                        cfg.psf.rotation_rad_per_nm, cfg.psf.background_counts)
    crb_loop = _crb.loop_mean_time_s(crb_cov, d, period, options.t_max_s, options.gamma_nm)
    floor = _crb.loop_mean_time_s(np.zeros((3, 3)), d, period, options.t_max_s,
                                  options.gamma_nm)
    row = {
        "estimator": estimator, "D": float(d), "theta": theta.tolist(),
        "theta_named": dict(zip(THETA_NAMES, (float(x) for x in theta), strict=True)),
        "n": summary.n, "mean_T_s": summary.mean_s, "mean_T_low_s": summary.mean_low_s,
        "mean_T_high_s": summary.mean_high_s, "median_T_s": summary.median_s,
        "std_T_s": summary.std_s, "full_fraction": summary.full_fraction,
        "full_low": summary.full_low, "full_high": summary.full_high,
        "hist_edges_s": list(summary.edges_s), "hist_counts": list(summary.counts),
        "tau_s": tau,
        "mean_counts_per_scan": float(np.nanmean(m.mean_counts_per_scan)),
        "count_rate_kcps": float(np.nanmean(m.count_rate_kcps)),
        "signal_kcps_per_lobe": float(np.nanmean(m.signal_kcps_per_lobe)),
        "E_xy_nm": float(np.nanmean(m.error_xy_nm)),
        "E_xyz_nm": float(np.nanmean(m.error_xyz_nm)),
        "mae_x_nm": float(np.nanmean(m.mae_nm[:, 0])),
        "mae_y_nm": float(np.nanmean(m.mae_nm[:, 1])),
        "mae_z_nm": float(np.nanmean(m.mae_nm[:, 2])),
        "crb_nm": crb_std.tolist(), "crb_loop_mean_T_s": crb_loop,
        "brownian_floor_mean_T_s": floor,
        "tracking_time_s": m.tracking_time_s.tolist(),
        "tuning": tuning, "budget_match": matched, "trajectories": options.trajectories,
        "seconds": {"tune": tune_time, "match": match_time, "evaluate": eval_time,
                    "total": time.monotonic() - started},
    }
    return row


def _checkpoint_path(out: Path, estimator: str, d: float) -> Path:
    return out / "checkpoints" / f"{estimator}_d{d:g}.json"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


CSV_COLUMNS = ("estimator", "D", "G", "R_nm", "n_points", "r_scan_nm", "k3_nm_per_rad",
               "mean_T_s", "mean_T_low_s", "mean_T_high_s", "median_T_s", "std_T_s",
               "full_fraction", "tau_s", "mean_counts_per_scan", "count_rate_kcps",
               "signal_kcps_per_lobe", "E_xy_nm", "E_xyz_nm", "mae_x_nm", "mae_y_nm",
               "mae_z_nm", "crb_x_nm", "crb_y_nm", "crb_z_nm", "crb_loop_mean_T_s",
               "brownian_floor_mean_T_s", "hist_counts", "tune_s", "evaluate_s")


def write_results(out: Path, options: EvaluateOptions, rows: Sequence[dict[str, Any]]
                  ) -> tuple[Path, Path]:
    """results.json (everything, per-run T included) and results.csv (one row per pair)."""
    data = {"format": RESULTS_FORMAT, "version": 1, "budget": dataclasses.asdict(
        options.tuning_budget()), "options": dataclasses.asdict(options),
        "results": list(rows)}
    jpath, cpath = out / "results.json", out / "results.csv"
    _write_atomic(jpath, json.dumps(data, indent=1, default=_finite))
    with cpath.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for r in rows:
            t = r["theta"]
            w.writerow([r["estimator"], r["D"], *t] + [r[c] for c in CSV_COLUMNS[7:22]]
                       + list(r["crb_nm"]) + [r["crb_loop_mean_T_s"],
                                              r["brownian_floor_mean_T_s"],
                                              " ".join(str(c) for c in r["hist_counts"]),
                                              round(r["seconds"]["tune"], 3),
                                              round(r["seconds"]["evaluate"], 3)])
    return jpath, cpath


def _pair_inputs(options: EvaluateOptions, estimator: str, d: float,
                 reference: dict[str, Any] | None) -> dict[str, Any]:
    """What one (estimator, D) row depends on beyond ``options.key()``: the params file's
    Theta (the file may be edited in place) and the C-bar the ML filter is matched to."""
    theta = theta_from_params_file(options, estimator, d)
    matched = estimator == "ml" and options.match_budget and reference is not None
    return {"params_theta": None if theta is None else theta.tolist(),
            "reference_counts": reference["mean_counts_per_scan"] if matched else None}


def run_evaluation(options: EvaluateOptions, *, progress: Any = None,
                   on_row: Callable[[dict[str, Any]], Any] | None = None
                   ) -> list[dict[str, Any]]:
    """The whole pipeline; see the module docstring. ``progress``: an object with
    ``start(label, total)``, ``update(phase, i, n)`` and ``done()`` (the CLI's tqdm bars)."""
    options.check()
    out = Path(options.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    key = options.key()
    if options.executor == "serial":
        try:
            import numba
            numba.set_num_threads(min(options.workers, numba.config.NUMBA_NUM_THREADS))
        except ImportError:   # pragma: no cover - numba is in the requirements
            pass
    from ..core.parallel import make_executor
    kind = options.executor
    rows: list[dict[str, Any]] = []
    ctx = make_executor(kind, workers=options.workers,
                        scheduler_address=options.dask_scheduler_address or None)
    with ctx as executor:
        for d in options.diffusions:
            reference = None
            for est in options.estimators:
                path = _checkpoint_path(out, est, d)
                inputs = _pair_inputs(options, est, d, reference)
                row = None
                if path.exists():
                    saved = json.loads(path.read_text())
                    if saved.get("key") == key and saved.get("inputs") == inputs:
                        row = saved["row"]
                if progress is not None:
                    progress.start(f"{est} D={d:g}", 1)
                if row is None:
                    row = evaluate_one(options, est, d, out, reference, executor,
                                       None if progress is None else progress.update)
                    _write_atomic(path, json.dumps({"key": key, "inputs": inputs, "row": row},
                                                   default=_finite))
                if progress is not None:
                    progress.done()
                if est == "halves":
                    reference = row
                rows.append(row)
                write_results(out, options, rows)
                if on_row is not None:
                    on_row(row)
    return rows

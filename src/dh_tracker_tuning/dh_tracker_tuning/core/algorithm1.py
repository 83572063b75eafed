"""The paper's robust tuning loop (Sec. III, Algorithm 1): :func:`tune`.

PSO (:func:`~.pso.minimize_pso`) on J over the training episodes, local refinement
(:func:`~.refine.refine`) with the episodes fixed, validation on fresh seeds, restarts while
the success rate is too low. Every phase checkpoints, so an interrupted run resumes to the
identical result.

The cost, eq. (objective), is J = E[T_track] - alpha E[C_bar] - lambda Std(T_track) over
the training episodes; the optimisers minimise -J. The paper gives no values for alpha and
lambda; :class:`TuneConfig` documents the defaults chosen here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_common.core.validation import ConfigError, check_int_range, check_range

from .checkpoint import write_atomic
from .episode import EpisodeConfig, n_scans
from .evaluator import (
    GEOMETRY_READINGS,
    THETA_NAMES,
    BatchEvaluation,
    config_to_theta,
    evaluate_batch,
)
from .parallel import EpisodeSet, ParallelEvaluator, TuningInterruptedError
from .pso import PsoIteration, PsoResult, minimize_pso
from .recorded import RecordedEpisodes
from .refine import RefineResult, refine
from .search_space import check_bounds, check_integrality

__all__ = [
    "PAPER_BOUNDS",
    "PAPER_INTEGRALITY",
    "PHASES",
    "TuneAttempt",
    "TuneConfig",
    "TuneProgress",
    "TuneResult",
    "TuningInterruptedError",
    "ValidationResult",
    "objective_j",
    "tune",
    "validate_theta",
]

Array = NDArray[np.float64]

#: Bounds of Theta = [G, R, n_CirclePts, r_scan, k3] from Sec. III (counts, nm, -, nm, nm/rad).
PAPER_BOUNDS: tuple[tuple[float, float], ...] = (
    (5.0, 100.0), (700.0, 1200.0), (15.0, 70.0), (700.0, 1200.0), (10.0, 220.0))
#: n_CirclePts is the only integer dimension.
PAPER_INTEGRALITY: tuple[bool, ...] = (False, False, True, False, False)


def _check_unit(name: str, value: Any) -> float:
    return check_range(name, value, 0.0, 1.0)


@dataclass(frozen=True)
class TuneConfig:
    """Settings of :func:`tune` (Algorithm 1).

    Attributes:
        alpha: weight of E[C_bar] in J, s per count. Not given in the paper; 0.01 s/count
            trades 10 counts per scan against 0.1 s of tracking.
        lambda_std: weight of Std(T_track) in J (dimensionless). Not given in the paper.
        std_ddof: delta degrees of freedom of Std(T_track) (1: MATLAB's std).
        bounds: box of Theta = [G, R, n_CirclePts, r_scan, k3]; the paper's by default.
        integrality: integer dimensions (n_CirclePts).
        geometry_reading: ``"swapped"`` or ``"literal"`` (see the evaluator module).
        n_train_episodes: |S_opt| (paper: 20).
        train_seed_start: S_opt = train_seed_start + [0, n_train_episodes).
        n_val_episodes: N_s, |S_val|.
        val_seed_start: S_val = val_seed_start + [0, n_val_episodes), disjoint from S_opt.
        t_val_s: validation time; None = 9 s for D <= ``t_val_d_split`` um^2/s, else 1 s.
        t_val_d_split: the D threshold of the automatic t_val, um^2/s.
        rho_star: required success rate rho* (paper: 0.9).
        max_restarts: R_max, PSO restarts while rho < rho* (paper: 3).
        swarm_size, max_iter, velocity_tol, inertia, cognitive, social, max_velocity:
            PSO settings (paper: 64 particles, 150 iterations).
        stall_iterations, function_tolerance: the PSO's stall stop (MATLAB
            ``particleswarm``'s defaults, 20 and 1e-6: the paper's "swarm converged"
            reading, docs/tuning.md); ``stall_iterations = 0`` runs to ``max_iter`` unless
            the velocities collapse.
        seed_swarm_with_base: put the base configuration's Theta (clipped to the bounds)
            into the first swarm.
        refine: run the local refinement after each PSO.
        refine_method, refine_maxfev: :func:`refine` settings.
        pso_seed: seed of the PSO's random numbers (attempt i uses ``[pso_seed, i]``).
        backend: evaluator backend, passed to ``evaluate_batch`` unchanged (``"auto"``,
            ``"numpy"``, ``"numba"``, ...); :func:`tune` checks it before it starts.

    ``n_train_episodes``, ``train_seed_start``, ``n_val_episodes`` and ``val_seed_start``
    describe the simulated episodes :func:`tune` uses when it is given no recorded ones.
    """

    alpha: float = 0.01
    lambda_std: float = 0.5
    std_ddof: int = 1
    bounds: tuple[tuple[float, float], ...] = PAPER_BOUNDS
    integrality: tuple[bool, ...] = PAPER_INTEGRALITY
    geometry_reading: str = "swapped"
    n_train_episodes: int = 20
    train_seed_start: int = 0
    n_val_episodes: int = 100
    val_seed_start: int = 1_000_000
    t_val_s: float | None = None
    t_val_d_split: float = 7.0
    rho_star: float = 0.9
    max_restarts: int = 3
    swarm_size: int = 64
    max_iter: int = 150
    velocity_tol: float = 1e-4
    stall_iterations: int = 20
    function_tolerance: float = 1e-6
    inertia: float = 0.7298
    cognitive: float = 1.49618
    social: float = 1.49618
    max_velocity: float = 0.5
    seed_swarm_with_base: bool = True
    refine: bool = True
    refine_method: str = "Powell"
    refine_maxfev: int = 200
    pso_seed: int = 0
    backend: str = "auto"

    def __post_init__(self) -> None:
        check_range("alpha", self.alpha, 0.0, 1e6)
        check_range("lambda_std", self.lambda_std, 0.0, 1e6)
        check_int_range("std_ddof", self.std_ddof, 0, 1)
        try:
            low, high = check_bounds(self.bounds)
            integ = check_integrality(self.integrality, low, high)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if low.size != len(THETA_NAMES):
            raise ConfigError(f"bounds has {low.size} rows; expected {len(THETA_NAMES)} for "
                              f"{THETA_NAMES}")
        if integ.size != len(THETA_NAMES) or not integ[2]:
            raise ConfigError(f"integrality = {self.integrality!r} is invalid; expected "
                              f"{len(THETA_NAMES)} flags with n_points (index 2) integral")
        object.__setattr__(self, "bounds", tuple((float(a), float(b)) for a, b in
                                                 zip(low, high, strict=True)))
        object.__setattr__(self, "integrality", tuple(bool(v) for v in integ))
        if self.geometry_reading not in GEOMETRY_READINGS:
            raise ConfigError(f"geometry_reading = {self.geometry_reading!r} is invalid; "
                              f"expected one of {GEOMETRY_READINGS}")
        check_int_range("n_train_episodes", self.n_train_episodes, 1 + self.std_ddof, 10**6)
        check_int_range("train_seed_start", self.train_seed_start, 0, 2**62)
        check_int_range("n_val_episodes", self.n_val_episodes, 1, 10**7)
        check_int_range("val_seed_start", self.val_seed_start, 0, 2**62)
        train = (self.train_seed_start, self.train_seed_start + self.n_train_episodes)
        val = (self.val_seed_start, self.val_seed_start + self.n_val_episodes)
        if train[0] < val[1] and val[0] < train[1]:
            raise ConfigError(f"validation seeds [{val[0]}, {val[1]}) overlap the training "
                              f"seeds [{train[0]}, {train[1]}); expected fresh seeds")
        if self.t_val_s is not None:
            check_range("t_val_s", self.t_val_s, 0.0, 1e5, low_open=True)
        check_range("t_val_d_split", self.t_val_d_split, 0.0, 1e3)
        _check_unit("rho_star", self.rho_star)
        check_int_range("max_restarts", self.max_restarts, 0, 1000)
        check_int_range("swarm_size", self.swarm_size, 2, 10**6)
        check_int_range("max_iter", self.max_iter, 1, 10**6)
        check_range("velocity_tol", self.velocity_tol, 0.0, 1e3)
        check_int_range("stall_iterations", self.stall_iterations, 0, 10**6)
        check_range("function_tolerance", self.function_tolerance, 0.0, 1e3)
        check_range("inertia", self.inertia, -1.0, 1.0)
        check_range("cognitive", self.cognitive, 0.0, 10.0)
        check_range("social", self.social, 0.0, 10.0)
        check_range("max_velocity", self.max_velocity, 0.0, 10.0, low_open=True)
        if self.refine_method not in ("Powell", "L-BFGS-B"):
            raise ConfigError(f"refine_method = {self.refine_method!r} is invalid; expected "
                              "'Powell' or 'L-BFGS-B'")
        check_int_range("refine_maxfev", self.refine_maxfev, 1, 10**7)
        check_int_range("pso_seed", self.pso_seed, 0, 2**62)
        if not isinstance(self.backend, str) or not self.backend:
            raise ConfigError(f"backend = {self.backend!r} is invalid; expected the name of "
                              "an evaluator backend ('auto', 'numpy', 'numba', ...)")

    def validation_time_s(self, diffusion_um2_per_s: float) -> float:
        """t_val: the configured value, else 9 s for D <= t_val_d_split, else 1 s."""
        if self.t_val_s is not None:
            return float(self.t_val_s)
        return 9.0 if diffusion_um2_per_s <= self.t_val_d_split else 1.0

    @property
    def train_seeds(self) -> NDArray[np.uint64]:
        """S_opt, shape ``(n_train_episodes,)``."""
        return (self.train_seed_start + np.arange(self.n_train_episodes)).astype(np.uint64)

    @property
    def val_seeds(self) -> NDArray[np.uint64]:
        """S_val, shape ``(n_val_episodes,)``."""
        return (self.val_seed_start + np.arange(self.n_val_episodes)).astype(np.uint64)


def objective_j(tracking_time_s: ArrayLike, mean_counts: ArrayLike, alpha: float,
                lambda_std: float, ddof: int = 1) -> Array:
    """J = E[T_track] - alpha E[C_bar] - lambda Std(T_track) over the last axis (episodes).

    Args:
        tracking_time_s: T_track, shape ``(P, E)``, s.
        mean_counts: C_bar per episode, shape ``(P, E)``, counts per scan (NaN for an
            episode without tracked scans; ignored, 0 if all are NaN).
        alpha: s per count.
        lambda_std: dimensionless.
        ddof: delta degrees of freedom of the standard deviation.

    Returns:
        J per row, shape ``(P,)``, s.
    """
    t = np.asarray(tracking_time_s, dtype=float)
    c = np.asarray(mean_counts, dtype=float)
    valid = np.isfinite(c)
    c_mean = np.where(valid.any(axis=-1),
                      np.sum(np.where(valid, c, 0.0), axis=-1) / np.maximum(valid.sum(-1), 1),
                      0.0)
    return t.mean(axis=-1) - alpha * c_mean - lambda_std * t.std(axis=-1, ddof=ddof)


@dataclass(frozen=True)
class ValidationResult:
    """Validation of one Theta on fresh episodes (Algorithm 1, step B).

    Attributes:
        rho: success rate, the fraction of episodes with T_track > t_val.
        t_val_s: the validation time, s.
        mean_tracking_time_s: mean T_track, s.
        mean_counts_per_scan: mean C_bar, counts.
        mae_nm: per-axis mean absolute error (mean over episodes), shape ``(3,)``, nm.
        tracking_time_s: T_track of every validation episode, shape ``(N_s,)``, s.
    """

    rho: float
    t_val_s: float
    mean_tracking_time_s: float
    mean_counts_per_scan: float
    mae_nm: Array
    tracking_time_s: Array

    def to_json(self) -> dict[str, Any]:
        """The fields as JSON values (floats exact; NaN as NaN)."""
        return {"rho": self.rho, "t_val_s": self.t_val_s,
                "mean_tracking_time_s": self.mean_tracking_time_s,
                "mean_counts_per_scan": self.mean_counts_per_scan,
                "mae_nm": self.mae_nm.tolist(), "tracking_time_s": self.tracking_time_s.tolist()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ValidationResult:
        return cls(float(data["rho"]), float(data["t_val_s"]),
                   float(data["mean_tracking_time_s"]), float(data["mean_counts_per_scan"]),
                   np.asarray(data["mae_nm"], dtype=float),
                   np.asarray(data["tracking_time_s"], dtype=float))


#: Evaluator interface: the signature of :func:`evaluate_batch`.
Evaluator = Callable[..., BatchEvaluation]


def _call_evaluator(evaluator: Evaluator | None, theta: Array, episodes: EpisodeSet
                    ) -> BatchEvaluation:
    if evaluator is None:
        return episodes.evaluate(theta, slice(None))
    if isinstance(evaluator, ParallelEvaluator):
        return evaluator.evaluate(theta, episodes)
    return evaluator(theta, episodes.base, episodes.seeds, episodes.trajectories_nm,
                     geometry_reading=episodes.geometry_reading, backend=episodes.backend)


def _validation_scans(base: EpisodeConfig, t_val_s: float) -> int:
    """Scans of a validation episode: t_val plus one scan."""
    return n_scans(dataclasses.replace(base, duration_s=float(t_val_s) + base.scan.period_s))


def validate_theta(theta: ArrayLike, base: EpisodeConfig, seeds: ArrayLike, t_val_s: float, *,
                   trajectories_nm: ArrayLike | None = None, geometry_reading: str = "swapped",
                   backend: str = "auto", evaluator: Evaluator | None = None
                   ) -> ValidationResult:
    """Run Theta on validation episodes long enough to tell T_track > t_val.

    The episodes last t_val plus one scan; an episode succeeds when it tracked more than
    round(t_val * rate) scans, i.e. T_track > t_val on the scan grid (no float ties).

    Args:
        theta: ``(5,)``.
        base: every other setting (its duration is replaced by t_val + one scan).
        seeds: ``(N_s,)`` validation seeds.
        t_val_s: t_val, s.
        trajectories_nm: recorded trajectories, ``(N_s, >= K_val, 3)`` nm, or None for the
            seeds' own Brownian motion.
        geometry_reading, backend: as for :func:`evaluate_batch`.
        evaluator: :func:`evaluate_batch` (None) or a drop-in such as a
            :class:`~dh_tracker_tuning.core.parallel.ParallelEvaluator`.
    """
    period = base.scan.period_s
    val_base = dataclasses.replace(base, duration_s=float(t_val_s) + period)
    episodes = EpisodeSet.make(val_base, seeds, trajectories_nm, geometry_reading, backend)
    ev = _call_evaluator(evaluator, np.asarray(theta, dtype=float)[None, :], episodes)
    m = ev.metrics
    needed = round(float(t_val_s) * base.scan.rate_hz)
    with np.errstate(all="ignore"):
        counts = float(np.nanmean(m.mean_counts_per_scan)) \
            if np.isfinite(m.mean_counts_per_scan).any() else math.nan
        mae = np.array([np.nanmean(m.mae_nm[:, i]) if np.isfinite(m.mae_nm[:, i]).any()
                        else math.nan for i in range(3)])
    return ValidationResult(rho=float(np.mean(m.tracked_scans > needed)), t_val_s=float(t_val_s),
                            mean_tracking_time_s=float(np.mean(m.tracking_time_s)),
                            mean_counts_per_scan=counts, mae_nm=mae,
                            tracking_time_s=m.tracking_time_s.copy())


@dataclass(frozen=True)
class TuneAttempt:
    """One pass of Algorithm 1 (PSO, refinement, validation).

    Attributes:
        attempt: 0 for the first run, i for the i-th restart.
        pso: the PSO result (its ``fun`` and ``history`` are -J).
        refined: the refinement result (None if disabled).
        theta: the attempt's Theta*, shape ``(5,)``.
        j: J(Theta*) on the training episodes, s.
        validation: the validation on fresh episodes.
        theta_history: the best Theta after each PSO iteration, ``(nit, 5)``.
    """

    attempt: int
    pso: PsoResult
    refined: RefineResult | None
    theta: Array
    j: float
    validation: ValidationResult
    theta_history: Array = field(default_factory=lambda: np.zeros((0, len(THETA_NAMES))))

    @property
    def j_history(self) -> Array:
        """Best J after each PSO iteration, s."""
        return -self.pso.history

    @property
    def evaluations(self) -> int:
        """Theta vectors evaluated: swarm particles, refinement points, the validation."""
        return self.pso.nfev + (0 if self.refined is None else self.refined.nfev) + 1


@dataclass(frozen=True)
class TuneResult:
    """Result of :func:`tune`: the attempt with the highest success rate (then J).

    Attributes:
        theta: Theta* = [G, R, n_points, r_scan, k3], shape ``(5,)``.
        j: J(Theta*) on the training episodes, s.
        rho: validation success rate.
        mean_tracking_time_s, mean_counts_per_scan, mae_nm: validation metrics.
        success: rho >= rho*.
        attempts: every attempt, in order (the history).
        config: the settings used.
        evaluations: Theta vectors evaluated over all attempts (each on every training
            episode; a validation counts once). The same for a resumed run.
        theta_named: Theta* by :data:`THETA_NAMES`.
        best_attempt: index of the attempt returned.
        n_train_episodes, n_val_episodes: episodes used.
    """

    theta: Array
    j: float
    rho: float
    mean_tracking_time_s: float
    mean_counts_per_scan: float
    mae_nm: Array
    success: bool
    attempts: tuple[TuneAttempt, ...]
    config: TuneConfig
    evaluations: int = 0
    theta_named: dict[str, float] = field(default_factory=dict)
    best_attempt: int = 0
    n_train_episodes: int = 0
    n_val_episodes: int = 0


#: Phases of a tuning run, in the order of :class:`TuneProgress` (and TuningProgress.msg).
PHASES: tuple[str, ...] = ("PSO", "REFINE", "VALIDATE", "DONE")


@dataclass(frozen=True)
class TuneProgress:
    """What the callback of :func:`tune` receives.

    Attributes:
        phase: one of :data:`PHASES`.
        attempt: 0 for the first run, i for the i-th restart.
        iteration: PSO iterations done in this attempt (REFINE: refinement evaluations).
        max_iter: the PSO's iteration budget.
        best_j: best J of this attempt so far (DONE: the result's), s.
        best_theta: the Theta of ``best_j``, ``(5,)``.
        rho: validation success rate, NaN until this attempt is validated (DONE: the
            result's).
        evaluations: Theta vectors evaluated so far, over all attempts.
        elapsed_s: wall time since :func:`tune` was called, s.
        pso: the PSO iteration (phase PSO), else None.
    """

    phase: str
    attempt: int
    iteration: int
    max_iter: int
    best_j: float
    best_theta: Array
    rho: float
    evaluations: int
    elapsed_s: float
    pso: PsoIteration | None = None


class _RefineLog:
    """The refinement's evaluations, appended to a JSON-lines file as they happen.

    Refinement is deterministic (fixed episodes, deterministic method), so after an
    interruption the rerun asks for the same points in the same order; the logged values
    are replayed without evaluating and the refinement continues where it stopped.
    """

    def __init__(self, path: Path | None, key: str, resume: bool) -> None:
        self.path = path
        self.values: dict[tuple[float, ...], float] = {}
        if path is None:
            return
        if resume and path.exists():
            lines = path.read_text().splitlines()
            header = json.loads(lines[0]) if lines else {}
            if header.get("key") != key:
                raise ValueError(f"refinement log {str(path)!r} was written for another "
                                 f"problem (checkpoint_key {header.get('key')!r}, here "
                                 f"{key!r}); delete it or pass resume=False")
            for line in lines[1:]:
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    break          # a line cut by the interruption: evaluated again
                self.values[tuple(float(v) for v in entry["x"])] = float(entry["f"])
        else:
            write_atomic(path, json.dumps({"key": key}) + "\n")

    def get(self, x: Array) -> float | None:
        return self.values.get(tuple(float(v) for v in x))

    def add(self, x: Array, value: float) -> None:
        self.values[tuple(float(v) for v in x)] = value
        if self.path is not None:
            with open(self.path, "a") as handle:
                handle.write(json.dumps({"x": [float(v) for v in x], "f": value}) + "\n")
                handle.flush()
                os.fsync(handle.fileno())


def _save_attempt(path: Path, key: str, refined: RefineResult | None, theta: Array, j: float,
                  validation: ValidationResult) -> None:
    data = {"key": key, "theta": theta.tolist(), "j": j, "validation": validation.to_json(),
            "refined": None if refined is None else {
                "x": refined.x.tolist(), "fun": refined.fun, "fun0": refined.fun0,
                "nfev": refined.nfev, "success": refined.success, "message": refined.message,
                "improved": refined.improved}}
    write_atomic(path, json.dumps(data))


def _load_attempt(path: Path, key: str
                  ) -> tuple[RefineResult | None, Array, float, ValidationResult] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"attempt record {str(path)!r} cannot be read: {exc}") from exc
    if data.get("key") != key:
        raise ValueError(f"attempt record {str(path)!r} was written for another problem "
                         f"(checkpoint_key {data.get('key')!r}, here {key!r}); delete it or "
                         "pass resume=False")
    r = data["refined"]
    refined = None if r is None else RefineResult(
        np.asarray(r["x"], dtype=float), float(r["fun"]), float(r["fun0"]), int(r["nfev"]),
        bool(r["success"]), str(r["message"]), bool(r["improved"]))
    return (refined, np.asarray(data["theta"], dtype=float), float(data["j"]),
            ValidationResult.from_json(data["validation"]))


def _check_episodes(name: str, episodes: RecordedEpisodes, base: EpisodeConfig,
                    scans: int, what: str) -> None:
    d_base = base.motion.diffusion_um2_per_s
    if not math.isclose(episodes.diffusion_um2_per_s, d_base, rel_tol=1e-9, abs_tol=1e-12):
        raise ConfigError(f"{name} episodes have D = {episodes.diffusion_um2_per_s:g} um^2/s "
                          f"but the tuning is for D = {d_base:g} um^2/s; expected episodes "
                          "of the tuned D")
    if not math.isclose(episodes.rate_hz, base.scan.rate_hz, rel_tol=1e-12):
        raise ConfigError(f"{name} episodes were sampled at {episodes.rate_hz:g} Hz but the "
                          f"tracker runs at {base.scan.rate_hz:g} Hz; expected the same rate")
    if episodes.n_scans < scans:
        raise ConfigError(f"{name} episodes last {episodes.duration_s:g} s ({episodes.n_scans} "
                          f"scans) but {what} needs {scans} scans; expected longer episodes")


def tune(
    base: EpisodeConfig,
    config: TuneConfig | None = None,
    *,
    train: RecordedEpisodes | None = None,
    validation: RecordedEpisodes | None = None,
    evaluator: Evaluator | None = None,
    checkpoint_dir: str | os.PathLike[str] | None = None,
    resume: bool = True,
    callback: Callable[[TuneProgress], Any] | None = None,
) -> TuneResult:
    """Algorithm 1: robust PSO of Theta for the base configuration's D.

    (A) PSO on -J over the training episodes S_opt, then :func:`refine` with the same
    episodes; (B) validation of Theta* on fresh episodes S_val; restart (A) with new PSO
    random numbers while rho < rho*, at most R_max times; (C) the attempt with the highest
    rho (ties: highest J) is returned.

    Args:
        base: everything except Theta; its ``duration_s`` is the training episode length
            (the paper optimised over 9 s) and its D sets the automatic t_val.
        config: :class:`TuneConfig` (defaults: the paper's settings).
        train: the training episodes (all of them are used; their first
            ``n_scans(base)`` scans); default: the seeds' own Brownian motion for
            ``config.train_seeds``. Their D and rate must be the base configuration's.
        validation: the validation episodes, at least t_val + one scan long, no seed shared
            with ``train``; default: ``config.val_seeds`` simulated for t_val + one scan.
        evaluator: :func:`evaluate_batch` (None: in this thread) or a drop-in with its
            signature, e.g. :class:`~dh_tracker_tuning.core.parallel.ParallelEvaluator`
            over a process pool or a Dask cluster (the same result).
        checkpoint_dir: directory for the PSO state of each attempt (``pso_attempt<i>.json``,
            written every iteration), the refinement's evaluations
            (``refine_attempt<i>.jsonl``) and each finished attempt (``attempt<i>.json``);
            an interrupted tuning resumes from them to the identical result.
        resume: continue from existing checkpoints (False: start over, overwriting them).
        callback: called with a :class:`TuneProgress` after every PSO iteration, every
            refinement evaluation, each validation and at the end; a true return value
            stops the tuning: :class:`~dh_tracker_tuning.core.parallel.TuningInterruptedError` is
            raised, the checkpoints up to that point are kept.

    Returns:
        :class:`TuneResult`.

    Raises:
        ConfigError: episodes of another D or rate, too short, or validation episodes
            sharing seeds with the training episodes.
        ValueError: an unknown backend, or checkpoints of another problem.
        TuningInterruptedError: the callback asked to stop.
    """
    started = time.monotonic()
    cfg = TuneConfig() if config is None else config
    low = np.array([b[0] for b in cfg.bounds])
    high = np.array([b[1] for b in cfg.bounds])
    d_um2 = base.motion.diffusion_um2_per_s
    rate = base.scan.rate_hz
    steps = n_scans(base)
    t_val = cfg.validation_time_s(d_um2)
    val_steps = _validation_scans(base, t_val)
    if train is None:
        train = RecordedEpisodes.simulate(cfg.train_seeds, d_um2, steps, rate)
    if validation is None:
        validation = RecordedEpisodes.simulate(cfg.val_seeds, d_um2, val_steps, rate)
    _check_episodes("training", train, base, steps,
                    f"a training episode of {base.duration_s:g} s")
    _check_episodes("validation", validation, base, val_steps,
                    f"validation with t_val = {t_val:g} s (t_val + one scan)")
    if train.n_episodes < 1 + cfg.std_ddof:
        raise ConfigError(f"{train.n_episodes} training episode(s); expected at least "
                          f"{1 + cfg.std_ddof} for Std(T_track) with ddof = {cfg.std_ddof}")
    shared = np.intersect1d(train.seeds, validation.seeds)
    if shared.size:
        raise ConfigError(f"validation episodes share seeds {shared[:5].tolist()} with the "
                          "training episodes; expected fresh episodes for validation")

    train_set = EpisodeSet.make(base, train.seeds, train.trajectories_nm[:, :steps],
                                cfg.geometry_reading, cfg.backend)
    val_base = dataclasses.replace(base, duration_s=float(t_val) + base.scan.period_s)
    val_set = EpisodeSet.make(val_base, validation.seeds,
                              validation.trajectories_nm[:, :val_steps], cfg.geometry_reading,
                              cfg.backend)
    base_theta = np.clip(config_to_theta(base, cfg.geometry_reading), low, high)
    # Check the backend (and Theta's mapping) here, on one scan, before any worker starts.
    one_scan = dataclasses.replace(base, duration_s=base.scan.period_s)
    evaluate_batch(base_theta[None, :], one_scan, train.seeds[:1],
                   train.trajectories_nm[:1, :1], geometry_reading=cfg.geometry_reading,
                   backend=cfg.backend)

    def neg_j(theta: Array) -> Array:
        ev = _call_evaluator(evaluator, theta, train_set)
        return -objective_j(ev.grid("tracking_time_s"), ev.grid("mean_counts_per_scan"),
                            cfg.alpha, cfg.lambda_std, cfg.std_ddof)

    ckpt_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
    # The objective is fixed by the base configuration, the settings (less the backend,
    # which gives the same counts) and the episodes: together they identify a checkpoint.
    cfg_key = dataclasses.replace(cfg, backend="auto")
    key = hashlib.sha256(repr((base, cfg_key)).encode() + train_set.key.encode()
                         ).hexdigest()[:16]
    val_key = hashlib.sha256((key + val_set.key).encode()).hexdigest()[:16]
    attempts: list[TuneAttempt] = []

    def report(progress: TuneProgress) -> None:
        if callback is not None and callback(progress):
            raise TuningInterruptedError(
                f"tuning stopped on request in attempt {progress.attempt}, phase "
                f"{progress.phase}, iteration {progress.iteration}"
                + (f"; checkpoints in {str(ckpt_dir)!r}" if ckpt_dir else ""))

    for attempt in range(cfg.max_restarts + 1):
        done_before = sum(a.evaluations for a in attempts)
        stop = {"requested": False}

        def on_iteration(info: PsoIteration, a: int = attempt, before: int = done_before,
                         flag: dict = stop) -> bool:
            try:
                report(TuneProgress("PSO", a, info.nit, cfg.max_iter, -info.fun, info.x.copy(),
                                    math.nan, before + info.nit * cfg.swarm_size,
                                    time.monotonic() - started, info))
            except TuningInterruptedError:
                flag["requested"] = True
                return True
            return False

        pso_path = None if ckpt_dir is None else ckpt_dir / f"pso_attempt{attempt}.json"
        pso = minimize_pso(
            neg_j, cfg.bounds, integrality=cfg.integrality, swarm_size=cfg.swarm_size,
            max_iter=cfg.max_iter, rng=np.random.default_rng([cfg.pso_seed, attempt]),
            callback=on_iteration, inertia=cfg.inertia, cognitive=cfg.cognitive,
            social=cfg.social, max_velocity=cfg.max_velocity, velocity_tol=cfg.velocity_tol,
            stall_iterations=cfg.stall_iterations, function_tolerance=cfg.function_tolerance,
            x0=base_theta if cfg.seed_swarm_with_base and attempt == 0 else None,
            checkpoint=pso_path, resume=resume, checkpoint_key=f"{key}/attempt{attempt}")
        if stop["requested"]:
            raise TuningInterruptedError(
                f"tuning stopped on request in attempt {attempt} after PSO iteration "
                f"{pso.nit}" + (f"; checkpoints in {str(ckpt_dir)!r}" if ckpt_dir else ""))
        theta_history = pso.x_history
        record = None if ckpt_dir is None else ckpt_dir / f"attempt{attempt}.json"
        loaded = _load_attempt(record, val_key) if record is not None and resume \
            and record.exists() else None
        if loaded is not None:
            refined, theta, j, val_result = loaded
        else:
            theta, j = pso.x.copy(), -pso.fun
            refined = None
            if cfg.refine:
                log = _RefineLog(None if ckpt_dir is None
                                 else ckpt_dir / f"refine_attempt{attempt}.jsonl",
                                 f"{key}/attempt{attempt}", resume)
                best = {"x": theta.copy(), "j": j, "n": 0}

                def neg_j_scalar(x: Array, a: int = attempt, before: int = done_before,
                                 pso_nfev: int = pso.nfev, log: _RefineLog = log,
                                 best: dict = best) -> float:
                    value = log.get(x)
                    if value is None:
                        value = float(neg_j(np.asarray(x, dtype=float)[None, :])[0])
                        log.add(x, value)
                    best["n"] += 1
                    if -value > best["j"]:
                        best["x"], best["j"] = np.asarray(x, dtype=float).copy(), -value
                    report(TuneProgress("REFINE", a, best["n"], cfg.max_iter, best["j"],
                                        best["x"].copy(), math.nan, before + pso_nfev + best["n"],
                                        time.monotonic() - started))
                    return value

                refined = refine(neg_j_scalar, theta, cfg.bounds, cfg.integrality,
                                 method=cfg.refine_method, maxfev=cfg.refine_maxfev)
                theta, j = refined.x.copy(), -refined.fun
            val_result = validate_theta(theta, base, validation.seeds, t_val,
                                        trajectories_nm=val_set.trajectories_nm,
                                        geometry_reading=cfg.geometry_reading,
                                        backend=cfg.backend, evaluator=evaluator)
            if record is not None:
                _save_attempt(record, val_key, refined, theta, float(j), val_result)
        result = TuneAttempt(attempt, pso, refined, theta, float(j), val_result, theta_history)
        attempts.append(result)
        report(TuneProgress("VALIDATE", attempt, pso.nit, cfg.max_iter, float(j), theta.copy(),
                            val_result.rho, done_before + result.evaluations,
                            time.monotonic() - started))
        if val_result.rho >= cfg.rho_star:
            break
    best_attempt = max(attempts, key=lambda a: (a.validation.rho, a.j))
    v = best_attempt.validation
    out = TuneResult(
        theta=best_attempt.theta.copy(), j=best_attempt.j, rho=v.rho,
        mean_tracking_time_s=v.mean_tracking_time_s, mean_counts_per_scan=v.mean_counts_per_scan,
        mae_nm=v.mae_nm.copy(), success=v.rho >= cfg.rho_star, attempts=tuple(attempts),
        config=cfg, evaluations=sum(a.evaluations for a in attempts),
        theta_named=dict(zip(THETA_NAMES, (float(x) for x in best_attempt.theta), strict=True)),
        best_attempt=best_attempt.attempt, n_train_episodes=train.n_episodes,
        n_val_episodes=validation.n_episodes)
    if callback is not None:      # the run is complete: a stop request changes nothing
        callback(TuneProgress("DONE", best_attempt.attempt, best_attempt.pso.nit, cfg.max_iter,
                              out.j, out.theta.copy(), out.rho, out.evaluations,
                              time.monotonic() - started))
    return out

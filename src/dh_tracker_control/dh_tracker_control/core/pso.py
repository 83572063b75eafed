"""Particle Swarm Optimization and the paper's robust tuning loop (Sec. III, Algorithm 1).

* :func:`minimize_pso`: global-best PSO with a SciPy-like interface. The objective takes
  the whole swarm at once (``(P, D) -> (P,)``), which is what the batch evaluator wants.
  Integer dimensions are rounded when evaluated, positions are clipped to the bounds, and
  the full state can be checkpointed after every iteration and resumed to the identical
  result.
* :func:`refine`: local refinement of the continuous dimensions with
  :func:`scipy.optimize.minimize` (the paper's ``fmincon`` step), integer dimensions fixed.
* :func:`tune`: Algorithm 1: PSO on J over the training episodes, refinement with the
  episodes fixed, validation on fresh seeds, restarts while the success rate is too low.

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
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from dh_tracker_sim.core.validation import ConfigError, check_int_range, check_range

from .episode import EpisodeConfig, n_scans
from .evaluator import (
    GEOMETRY_READINGS,
    THETA_NAMES,
    BatchEvaluation,
    config_to_theta,
    evaluate_batch,
)
from .parallel import EpisodeSet, ParallelEvaluator, TuningInterruptedError
from .recorded import RecordedEpisodes

__all__ = [
    "PAPER_BOUNDS",
    "PAPER_INTEGRALITY",
    "PHASES",
    "PsoIteration",
    "PsoResult",
    "RefineResult",
    "TuneAttempt",
    "TuneConfig",
    "TuneProgress",
    "TuneResult",
    "TuningInterruptedError",
    "ValidationResult",
    "minimize_pso",
    "objective_j",
    "refine",
    "tune",
    "validate_theta",
]

Array = NDArray[np.float64]

#: Bounds of Theta = [G, R, n_CirclePts, r_scan, k3] from Sec. III (counts, nm, -, nm, nm/rad).
PAPER_BOUNDS: tuple[tuple[float, float], ...] = (
    (5.0, 100.0), (700.0, 1200.0), (15.0, 70.0), (700.0, 1200.0), (10.0, 220.0))
#: n_CirclePts is the only integer dimension.
PAPER_INTEGRALITY: tuple[bool, ...] = (False, False, True, False, False)

_CHECKPOINT_FORMAT = "dh_tracker.pso_checkpoint"
_CHECKPOINT_VERSION = 1


# --------------------------------------------------------------------------- validation

def _check_bounds(bounds: Any) -> tuple[Array, Array]:
    """(low, high) arrays of shape (D,) from ``[(low, high), ...]`` or a scipy ``Bounds``."""
    if hasattr(bounds, "lb") and hasattr(bounds, "ub"):
        array = np.stack(np.broadcast_arrays(np.asarray(bounds.lb, dtype=float),
                                             np.asarray(bounds.ub, dtype=float)), axis=-1)
    else:
        try:
            array = np.asarray(bounds, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"bounds = {bounds!r} is not numeric; expected a sequence of "
                             "(low, high) pairs, shape (D, 2)") from None
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 1:
        raise ValueError(f"bounds has shape {array.shape}; expected a sequence of (low, high) "
                         "pairs, shape (D, 2) with D >= 1")
    for i, (low, high) in enumerate(array.tolist()):
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError(f"bounds[{i}] = ({low!r}, {high!r}) is not finite; expected "
                             "finite low < high")
        if not low < high:
            raise ValueError(f"bounds[{i}] = ({low!r}, {high!r}) is empty; expected low < high")
    return array[:, 0].copy(), array[:, 1].copy()


def _check_integrality(integrality: Any, low: Array, high: Array) -> NDArray[np.bool_]:
    dim = low.size
    if integrality is None:
        return np.zeros(dim, dtype=bool)
    mask = np.asarray(integrality)
    if mask.shape == ():
        mask = np.full(dim, bool(mask))
    if mask.shape != (dim,):
        raise ValueError(f"integrality has shape {mask.shape}; expected ({dim},), one flag per "
                         "dimension of bounds")
    mask = mask.astype(bool)
    for i in np.flatnonzero(mask).tolist():
        if math.ceil(low[i]) > math.floor(high[i]):
            raise ValueError(f"bounds[{i}] = ({float(low[i])!r}, {float(high[i])!r}) holds no "
                             "integer; expected at least one for an integer dimension")
    return mask


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r} is not an integer; expected an integer "
                         f">= {minimum}")
    if value < minimum:
        raise ValueError(f"{name} = {value!r} is too small; expected an integer >= {minimum}")
    return int(value)


def _check_real(name: str, value: Any, low: float = 0.0, high: float = math.inf,
                low_open: bool = False) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    bad_low = number <= low if low_open else number < low
    if math.isnan(number) or bad_low or number > high:
        left = "(" if low_open else "["
        raise ValueError(f"{name} = {value!r} is out of range; expected a value in "
                         f"{left}{low:g}, {high:g}]")
    return number


def _as_generator(rng: Any) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer, np.random.SeedSequence)) \
            and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng = {rng!r} is invalid; expected None, an int seed, a SeedSequence "
                     "or a numpy Generator")


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class PsoResult:
    """Result of :func:`minimize_pso` (SciPy ``OptimizeResult``-like).

    Attributes:
        x: best position found, shape ``(D,)`` (integer dimensions integral).
        fun: objective at ``x``.
        nit: iterations run (swarm evaluations), including those before a resume.
        nfev: objective evaluations (particles evaluated).
        success: True if the swarm's velocities collapsed (converged).
        message: why it stopped.
        history: best objective after each iteration, shape ``(nit,)``.
        resumed_at: iteration the run was resumed from (0 for a fresh run).
        x_history: best position after each iteration, shape ``(nit, D)``.
    """

    x: Array
    fun: float
    nit: int
    nfev: int
    success: bool
    message: str
    history: Array
    resumed_at: int = 0
    x_history: Array = field(default_factory=lambda: np.zeros((0, 0)))


@dataclass(frozen=True)
class PsoIteration:
    """What the callback of :func:`minimize_pso` receives after each iteration (copies).

    Attributes:
        nit: iterations completed.
        x, fun: best position and value so far.
        positions: positions evaluated in this iteration, ``(P, D)``.
        values: their objective values, ``(P,)``.
        max_velocity: max |v| / (high - low) after the update.
    """

    nit: int
    x: Array
    fun: float
    positions: Array
    values: Array
    max_velocity: float


@dataclass
class _SwarmState:
    positions: Array
    velocities: Array
    pbest_x: Array
    pbest_f: Array
    gbest_x: Array
    gbest_f: float
    nit: int
    nfev: int
    history: list[float]
    collapsed: bool = False
    x_history: list[list[float]] = field(default_factory=list)


# --------------------------------------------------------------------------- checkpoint

def _encode(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    return value


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if "__ndarray__" in value:
            return np.asarray(value["__ndarray__"], dtype=value["dtype"])
        return {k: _decode(v) for k, v in value.items()}
    return value


def _rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return _encode(rng.bit_generator.state)


def _restore_rng(state: dict[str, Any]) -> np.random.Generator:
    state = _decode(state)
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _save_checkpoint(path: Path, problem: dict[str, Any], state: _SwarmState,
                     rng: np.random.Generator) -> None:
    data = {
        "format": _CHECKPOINT_FORMAT,
        "version": _CHECKPOINT_VERSION,
        "problem": problem,
        "nit": state.nit,
        "nfev": state.nfev,
        "collapsed": state.collapsed,
        "positions": state.positions.tolist(),
        "velocities": state.velocities.tolist(),
        "pbest_x": state.pbest_x.tolist(),
        "pbest_f": state.pbest_f.tolist(),
        "gbest_x": state.gbest_x.tolist(),
        "gbest_f": state.gbest_f,
        "history": list(state.history),
        "x_history": state.x_history,
        "rng": _rng_state(rng),
    }
    # Python's json writes floats with repr (exact round trip) and inf as Infinity.
    _write_atomic(path, json.dumps(data))


def _load_checkpoint(path: Path,
                     problem: dict[str, Any]) -> tuple[_SwarmState, np.random.Generator]:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} cannot be read: {exc}") from exc
    if data.get("format") != _CHECKPOINT_FORMAT or data.get("version") != _CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {str(path)!r} is not a version {_CHECKPOINT_VERSION} "
                         f"PSO checkpoint (format {data.get('format')!r}, version "
                         f"{data.get('version')!r})")
    saved = data["problem"]
    for key, value in problem.items():
        if saved.get(key) != value:
            raise ValueError(f"checkpoint {str(path)!r} was written for another problem: "
                             f"{key} = {saved.get(key)!r} there, {value!r} here; delete it or "
                             "pass resume=False")
    state = _SwarmState(
        positions=np.asarray(data["positions"], dtype=float),
        velocities=np.asarray(data["velocities"], dtype=float),
        pbest_x=np.asarray(data["pbest_x"], dtype=float),
        pbest_f=np.asarray(data["pbest_f"], dtype=float),
        gbest_x=np.asarray(data["gbest_x"], dtype=float),
        gbest_f=float(data["gbest_f"]),
        nit=int(data["nit"]),
        nfev=int(data["nfev"]),
        history=[float(v) for v in data["history"]],
        collapsed=bool(data["collapsed"]),
        x_history=[[float(v) for v in x] for x in data.get("x_history", [])],
    )
    return state, _restore_rng(data["rng"])


# --------------------------------------------------------------------------- PSO

def _evaluable(positions: Array, integrality: NDArray[np.bool_], int_low: Array,
               int_high: Array) -> Array:
    """Positions as evaluated: integer dimensions rounded (half to even) into range."""
    out = positions.copy()
    if integrality.any():
        out[:, integrality] = np.clip(np.round(positions[:, integrality]), int_low, int_high)
    return out


def minimize_pso(
    func: Callable[[Array], ArrayLike],
    bounds: Any,
    *,
    integrality: ArrayLike | None = None,
    swarm_size: int = 64,
    max_iter: int = 150,
    rng: Any = None,
    callback: Callable[[PsoIteration], Any] | None = None,
    inertia: float = 0.7298,
    cognitive: float = 1.49618,
    social: float = 1.49618,
    max_velocity: float = 0.5,
    initial_velocity: float = 0.1,
    velocity_tol: float = 1e-4,
    x0: ArrayLike | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = True,
    checkpoint_key: str | None = None,
) -> PsoResult:
    """Minimise ``func`` over a box with global-best Particle Swarm Optimization.

    Each iteration evaluates the whole swarm, updates the personal and global bests, then
    moves every particle: v <- w v + c1 r1 (p_best - x) + c2 r2 (g_best - x), with r1, r2
    uniform in [0, 1) per particle and dimension, |v| clipped to ``max_velocity`` times the
    bound width, x <- clip(x + v, low, high), and the velocity components that hit a bound
    set to zero. Defaults are Clerc's constriction coefficients.

    Args:
        func: objective of the whole swarm: positions ``(P, D)`` -> values ``(P,)``.
            Non-finite values count as +inf.
        bounds: ``[(low, high)] * D`` (or an object with ``lb`` and ``ub``), low < high.
        integrality: per-dimension flags (shape ``(D,)``); integer dimensions are rounded
            to the nearest integer in bounds when evaluated, so ``func`` sees and ``x`` holds
            integral values there. The particles' positions stay continuous.
        swarm_size: P >= 2.
        max_iter: maximum number of iterations (swarm evaluations), >= 1.
        rng: int seed, SeedSequence, numpy Generator (used and advanced in place) or None
            (fresh entropy). No global random state is used.
        callback: called with a :class:`PsoIteration` after every iteration, after the
            checkpoint is written; a true return value stops the run.
        inertia, cognitive, social: w, c1, c2.
        max_velocity: velocity clip, fraction of the bound width (> 0).
        initial_velocity: initial velocities uniform in +/- this fraction of the width.
        velocity_tol: stop when max |v| / width < this (velocities collapsed).
        x0: optional initial positions for the first particles, shape ``(k, D)`` or
            ``(D,)``, k <= P, inside the bounds; the rest are uniform in the box.
        checkpoint: file to write the full state to (JSON, atomically) after every
            iteration.
        resume: with an existing ``checkpoint`` of the same problem, continue from it; the
            result is identical to an uninterrupted run. ``rng`` and ``x0`` are then
            ignored (the generator's state comes from the checkpoint); ``max_iter`` may
            differ (a run can be extended).
        checkpoint_key: identifies the objective (which the checkpoint cannot check
            itself); a checkpoint written with another key is refused.

    Returns:
        :class:`PsoResult`.

    Raises:
        ValueError: bad bounds, integrality, counts, coefficients, ``x0``, objective output
            shape, or a checkpoint of another problem; the message names the value.
    """
    low, high = _check_bounds(bounds)
    dim = low.size
    integ = _check_integrality(integrality, low, high)
    swarm_size = _check_count("swarm_size", swarm_size, 2)
    max_iter = _check_count("max_iter", max_iter, 1)
    inertia = _check_real("inertia", inertia, -1.0, 1.0)
    cognitive = _check_real("cognitive", cognitive)
    social = _check_real("social", social)
    max_velocity = _check_real("max_velocity", max_velocity, 0.0, low_open=True)
    initial_velocity = _check_real("initial_velocity", initial_velocity)
    velocity_tol = _check_real("velocity_tol", velocity_tol)
    width = high - low
    int_low = np.ceil(low[integ])
    int_high = np.floor(high[integ])
    vmax = max_velocity * width

    problem = {
        "low": low.tolist(), "high": high.tolist(), "integrality": integ.tolist(),
        "swarm_size": swarm_size, "inertia": inertia, "cognitive": cognitive,
        "social": social, "max_velocity": max_velocity, "initial_velocity": initial_velocity,
        "velocity_tol": velocity_tol, "checkpoint_key": checkpoint_key,
    }
    path = Path(checkpoint) if checkpoint is not None else None

    if path is not None and resume and path.exists():
        state, gen = _load_checkpoint(path, problem)
        resumed_at = state.nit
    else:
        gen = _as_generator(rng)
        positions = low + width * gen.random((swarm_size, dim))
        if x0 is not None:
            start = np.atleast_2d(np.asarray(x0, dtype=float))
            if start.ndim != 2 or start.shape[1] != dim or start.shape[0] > swarm_size:
                raise ValueError(f"x0 has shape {np.shape(x0)}; expected (k, {dim}) with "
                                 f"k <= swarm_size = {swarm_size}")
            if not np.all(np.isfinite(start)) or np.any(start < low) or np.any(start > high):
                raise ValueError(f"x0 = {start.tolist()!r} is not inside the bounds")
            positions[:start.shape[0]] = start
        velocities = initial_velocity * width * (2.0 * gen.random((swarm_size, dim)) - 1.0)
        state = _SwarmState(
            positions=positions, velocities=velocities,
            pbest_x=_evaluable(positions, integ, int_low, int_high),
            pbest_f=np.full(swarm_size, np.inf), gbest_x=_evaluable(positions[:1], integ,
                                                                    int_low, int_high)[0],
            gbest_f=math.inf, nit=0, nfev=0, history=[])
        resumed_at = 0

    stopped_by_callback = False
    while not state.collapsed and state.nit < max_iter and not stopped_by_callback:
        evaluated = _evaluable(state.positions, integ, int_low, int_high)
        values = np.asarray(func(evaluated.copy()), dtype=float)
        if values.shape != (swarm_size,):
            raise ValueError(f"func returned shape {values.shape}; expected ({swarm_size},), "
                             "one value per particle")
        values = np.where(np.isfinite(values), values, np.inf)
        state.nfev += swarm_size
        better = values < state.pbest_f
        state.pbest_x[better] = evaluated[better]
        state.pbest_f[better] = values[better]
        best = int(np.argmin(state.pbest_f))
        if state.pbest_f[best] < state.gbest_f:
            state.gbest_f = float(state.pbest_f[best])
            state.gbest_x = state.pbest_x[best].copy()
        state.history.append(state.gbest_f)
        state.x_history.append(state.gbest_x.tolist())
        state.nit += 1

        r1 = gen.random((swarm_size, dim))
        r2 = gen.random((swarm_size, dim))
        velocities = (inertia * state.velocities
                      + cognitive * r1 * (state.pbest_x - state.positions)
                      + social * r2 * (state.gbest_x - state.positions))
        velocities = np.clip(velocities, -vmax, vmax)
        speed = float(np.max(np.abs(velocities) / width))
        moved = state.positions + velocities
        outside = (moved < low) | (moved > high)
        state.positions = np.clip(moved, low, high)
        state.velocities = np.where(outside, 0.0, velocities)
        state.collapsed = speed < velocity_tol

        if path is not None:
            _save_checkpoint(path, problem, state, gen)
        if callback is not None:
            info = PsoIteration(nit=state.nit, x=state.gbest_x.copy(), fun=state.gbest_f,
                                positions=evaluated, values=values.copy(), max_velocity=speed)
            stopped_by_callback = bool(callback(info))

    if state.collapsed:
        success, message = True, "Swarm velocities collapsed below velocity_tol."
    elif stopped_by_callback:
        success, message = False, "Stopped by the callback."
    else:
        success, message = False, "Maximum number of iterations reached."
    return PsoResult(x=state.gbest_x.copy(), fun=float(state.gbest_f), nit=state.nit,
                     nfev=state.nfev, success=success, message=message,
                     history=np.asarray(state.history, dtype=float), resumed_at=resumed_at,
                     x_history=np.asarray(state.x_history, dtype=float).reshape(-1, dim))


# --------------------------------------------------------------------------- refinement

@dataclass(frozen=True)
class RefineResult:
    """Result of :func:`refine`.

    Attributes:
        x: refined point, shape ``(D,)`` (integer dimensions as in ``x0``, rounded).
        fun: objective at ``x`` (never above the value at ``x0``).
        fun0: objective at ``x0``.
        nfev: objective evaluations.
        success, message: from :func:`scipy.optimize.minimize`.
        improved: whether ``x`` is better than ``x0``.
    """

    x: Array
    fun: float
    fun0: float
    nfev: int
    success: bool
    message: str
    improved: bool


def refine(
    func_scalar: Callable[[Array], float],
    x0: ArrayLike,
    bounds: Any,
    integrality: ArrayLike | None = None,
    *,
    method: str = "Powell",
    maxfev: int = 200,
    options: dict[str, Any] | None = None,
) -> RefineResult:
    """Local refinement over the continuous dimensions, integer dimensions held fixed.

    The continuous dimensions are rescaled to [0, 1] (their bounds), so the step sizes of
    the local method do not depend on the units. ``"Powell"`` (derivative-free, the default,
    suited to Monte-Carlo objectives with fixed seeds, which are piecewise constant) or
    ``"L-BFGS-B"`` (finite differences), both with bounds.

    Args:
        func_scalar: objective of one point, shape ``(D,)`` -> float.
        x0: start, shape ``(D,)``, inside the bounds.
        bounds: as for :func:`minimize_pso`.
        integrality: per-dimension integer flags, shape ``(D,)``.
        method: ``"Powell"`` or ``"L-BFGS-B"``.
        maxfev: budget of objective evaluations (>= 1).
        options: extra options for :func:`scipy.optimize.minimize`.

    Returns:
        :class:`RefineResult`; the better of the start and the local optimum.
    """
    low, high = _check_bounds(bounds)
    integ = _check_integrality(integrality, low, high)
    if method not in ("Powell", "L-BFGS-B"):
        raise ValueError(f"method = {method!r} is invalid; expected 'Powell' or 'L-BFGS-B'")
    maxfev = _check_count("maxfev", maxfev, 1)
    start = np.asarray(x0, dtype=float).copy()
    if start.shape != low.shape or not np.all(np.isfinite(start)):
        raise ValueError(f"x0 has shape {start.shape}; expected ({low.size},), finite")
    if np.any(start < low) or np.any(start > high):
        raise ValueError(f"x0 = {start.tolist()!r} is not inside the bounds")
    start[integ] = np.clip(np.round(start[integ]), np.ceil(low[integ]), np.floor(high[integ]))
    free = ~integ
    nfev = 0

    def full(z: Array) -> Array:
        point = start.copy()
        point[free] = low[free] + np.clip(z, 0.0, 1.0) * (high[free] - low[free])
        return point

    def scalar(z: Array) -> float:
        nonlocal nfev
        nfev += 1
        value = float(func_scalar(full(z)))
        return value if math.isfinite(value) else math.inf

    fun0 = scalar((start[free] - low[free]) / (high[free] - low[free]))
    if not free.any():
        return RefineResult(start, fun0, fun0, nfev, True, "No continuous dimension.", False)
    z0 = (start[free] - low[free]) / (high[free] - low[free])
    opts: dict[str, Any] = ({"maxfev": maxfev, "xtol": 1e-3, "ftol": 1e-6}
                            if method == "Powell" else {"maxfun": maxfev})
    opts.update(options or {})
    res = minimize(scalar, z0, method=method, bounds=[(0.0, 1.0)] * int(free.sum()),
                   options=opts)
    x_new = full(np.asarray(res.x, dtype=float))
    f_new = float(res.fun)
    if f_new < fun0:
        return RefineResult(x_new, f_new, fun0, nfev, bool(res.success), str(res.message), True)
    return RefineResult(start, fun0, fun0, nfev, bool(res.success), str(res.message), False)


# --------------------------------------------------------------------------- tuning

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
            low, high = _check_bounds(self.bounds)
            integ = _check_integrality(self.integrality, low, high)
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
            :class:`~dh_tracker_control.core.parallel.ParallelEvaluator`.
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
            _write_atomic(path, json.dumps({"key": key}) + "\n")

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
    _write_atomic(path, json.dumps(data))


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
            signature, e.g. :class:`~dh_tracker_control.core.parallel.ParallelEvaluator`
            over a process pool or a Dask cluster (the same result).
        checkpoint_dir: directory for the PSO state of each attempt (``pso_attempt<i>.json``,
            written every iteration), the refinement's evaluations
            (``refine_attempt<i>.jsonl``) and each finished attempt (``attempt<i>.json``);
            an interrupted tuning resumes from them to the identical result.
        resume: continue from existing checkpoints (False: start over, overwriting them).
        callback: called with a :class:`TuneProgress` after every PSO iteration, every
            refinement evaluation, each validation and at the end; a true return value
            stops the tuning: :class:`~dh_tracker_control.core.parallel.TuningInterruptedError` is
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

"""Particle Swarm Optimization with a SciPy-like interface (:func:`minimize_pso`).

The objective takes the whole swarm at once (``(P, D) -> (P,)``), which is what the batch
evaluator wants. Integer dimensions are rounded when evaluated, positions are clipped to the
bounds, and the full state can be checkpointed after every iteration and resumed to the
identical result.

Two stopping rules besides the iteration cap: the swarm's velocities collapsing
(``velocity_tol``), and MATLAB ``particleswarm``'s stall rule (``stall_iterations``,
``function_tolerance``): the best value improved by less than the tolerance over the last
``stall_iterations`` iterations, relative to ``max(1, |best|)``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checkpoint import restore_rng, rng_state, write_atomic
from .search_space import as_generator, check_bounds, check_count, check_integrality, check_real

__all__ = ["PsoIteration", "PsoResult", "minimize_pso", "stalled"]

Array = NDArray[np.float64]

_CHECKPOINT_FORMAT = "dh_tracker.pso_checkpoint"
_CHECKPOINT_VERSION = 1


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class PsoResult:
    """Result of :func:`minimize_pso` (SciPy ``OptimizeResult``-like).

    Attributes:
        x: best position found, shape ``(D,)`` (integer dimensions integral).
        fun: objective at ``x``.
        nit: iterations run (swarm evaluations), including those before a resume.
        nfev: objective evaluations (particles evaluated).
        success: True if the swarm converged (its velocities collapsed, or its best value
            stalled).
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
        "rng": rng_state(rng),
    }
    # Python's json writes floats with repr (exact round trip) and inf as Infinity.
    write_atomic(path, json.dumps(data))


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
    return state, restore_rng(data["rng"])


# --------------------------------------------------------------------------- PSO

def stalled(history: list[float] | Array, stall_iterations: int,
            function_tolerance: float) -> bool:
    """MATLAB ``particleswarm``'s stall rule on a best-value history (one per iteration).

    True when ``stall_iterations`` > 0, more than that many iterations have run, and
    ``|f[k - S] - f[k]| / max(1, |f[k]|) < function_tolerance`` with f the best value after
    each iteration, k the last and S = ``stall_iterations`` (a non-finite value in the
    window never stalls).
    """
    if stall_iterations <= 0 or len(history) <= stall_iterations:
        return False
    now, then = float(history[-1]), float(history[-1 - stall_iterations])
    if not (math.isfinite(now) and math.isfinite(then)):
        return False
    return abs(then - now) / max(1.0, abs(now)) < function_tolerance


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
    stall_iterations: int = 0,
    function_tolerance: float = 1e-6,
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
        stall_iterations, function_tolerance: stop when the best value improved by less
            than ``function_tolerance`` (relative to max(1, |best|)) over the last
            ``stall_iterations`` iterations (:func:`stalled`; MATLAB's defaults are 20 and
            1e-6); 0 turns the rule off.
        x0: optional initial positions for the first particles, shape ``(k, D)`` or
            ``(D,)``, k <= P, inside the bounds; the rest are uniform in the box.
        checkpoint: file to write the full state to (JSON, atomically) after every
            iteration.
        resume: with an existing ``checkpoint`` of the same problem, continue from it; the
            result is identical to an uninterrupted run. ``rng`` and ``x0`` are then
            ignored (the generator's state comes from the checkpoint); ``max_iter`` and
            the stall settings may differ (a run can be extended).
        checkpoint_key: identifies the objective (which the checkpoint cannot check
            itself); a checkpoint written with another key is refused.

    Returns:
        :class:`PsoResult`.

    Raises:
        ValueError: bad bounds, integrality, counts, coefficients, ``x0``, objective output
            shape, or a checkpoint of another problem; the message names the value.
    """
    low, high = check_bounds(bounds)
    dim = low.size
    integ = check_integrality(integrality, low, high)
    swarm_size = check_count("swarm_size", swarm_size, 2)
    max_iter = check_count("max_iter", max_iter, 1)
    inertia = check_real("inertia", inertia, -1.0, 1.0)
    cognitive = check_real("cognitive", cognitive)
    social = check_real("social", social)
    max_velocity = check_real("max_velocity", max_velocity, 0.0, low_open=True)
    initial_velocity = check_real("initial_velocity", initial_velocity)
    velocity_tol = check_real("velocity_tol", velocity_tol)
    stall_iterations = check_count("stall_iterations", stall_iterations, 0)
    function_tolerance = check_real("function_tolerance", function_tolerance)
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
        gen = as_generator(rng)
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
    is_stalled = stalled(state.history, stall_iterations, function_tolerance)
    while (not state.collapsed and not is_stalled and state.nit < max_iter
           and not stopped_by_callback):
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
        is_stalled = stalled(state.history, stall_iterations, function_tolerance)

        if path is not None:
            _save_checkpoint(path, problem, state, gen)
        if callback is not None:
            info = PsoIteration(nit=state.nit, x=state.gbest_x.copy(), fun=state.gbest_f,
                                positions=evaluated, values=values.copy(), max_velocity=speed)
            stopped_by_callback = bool(callback(info))

    if state.collapsed:
        success, message = True, "Swarm velocities collapsed below velocity_tol."
    elif is_stalled:
        success, message = True, (f"Best value changed by less than function_tolerance over "
                                  f"the last {stall_iterations} iterations (stalled).")
    elif stopped_by_callback:
        success, message = False, "Stopped by the callback."
    else:
        success, message = False, "Maximum number of iterations reached."
    return PsoResult(x=state.gbest_x.copy(), fun=float(state.gbest_f), nit=state.nit,
                     nfev=state.nfev, success=success, message=message,
                     history=np.asarray(state.history, dtype=float), resumed_at=resumed_at,
                     x_history=np.asarray(state.x_history, dtype=float).reshape(-1, dim))

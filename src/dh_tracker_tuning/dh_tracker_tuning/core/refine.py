"""Local refinement of a PSO optimum (the paper's ``fmincon`` step): the continuous
dimensions with :func:`scipy.optimize.minimize`, the integer dimensions held fixed."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from .search_space import check_bounds, check_count, check_integrality

__all__ = ["RefineResult", "refine"]

Array = NDArray[np.float64]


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
    low, high = check_bounds(bounds)
    integ = check_integrality(integrality, low, high)
    if method not in ("Powell", "L-BFGS-B"):
        raise ValueError(f"method = {method!r} is invalid; expected 'Powell' or 'L-BFGS-B'")
    maxfev = check_count("maxfev", maxfev, 1)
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

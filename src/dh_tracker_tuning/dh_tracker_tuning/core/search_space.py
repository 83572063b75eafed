"""Checks of an optimisation problem's search space and settings, shared by the PSO and
the local refinement: bounds, integer dimensions, counts, reals, random generators."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["as_generator", "check_bounds", "check_count", "check_integrality", "check_real"]

Array = NDArray[np.float64]


def check_bounds(bounds: Any) -> tuple[Array, Array]:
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


def check_integrality(integrality: Any, low: Array, high: Array) -> NDArray[np.bool_]:
    """Per-dimension integer flags, shape ``(D,)``; each integer dimension must hold an integer."""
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


def check_count(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int, checked to be an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r} is not an integer; expected an integer "
                         f">= {minimum}")
    if value < minimum:
        raise ValueError(f"{name} = {value!r} is too small; expected an integer >= {minimum}")
    return int(value)


def check_real(name: str, value: Any, low: float = 0.0, high: float = math.inf,
                low_open: bool = False) -> float:
    """``value`` as a float, checked to lie in [low, high] (or (low, high])."""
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


def as_generator(rng: Any) -> np.random.Generator:
    """A numpy Generator from None, a seed, a SeedSequence or a Generator."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer, np.random.SeedSequence)) \
            and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng = {rng!r} is invalid; expected None, an int seed, a SeedSequence "
                     "or a numpy Generator")

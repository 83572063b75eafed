"""Counter-based random streams: every draw is a pure function of (seed, stream, step, index).

A closed-loop episode draws its photon noise at points that depend on where the tracker is,
so the noise cannot be recorded and replayed. Instead every random number is computed from
its coordinates: the node graph, the reference runner and the batch evaluator all draw the
same value for the same (seed, stream, step, index) no matter in which order, in which
process or in which batch they ask for it. This also gives the tuner common random numbers.

The mixer is SplitMix64's finaliser applied to a chained combination of the coordinates;
uniforms carry 52 random bits and lie strictly inside (0, 1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Stream", "standard_normal", "uniform"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S12 = (np.uint64(s) for s in (30, 27, 31, 12))
_TWO_TO_MINUS_52 = 2.0**-52


class Stream:
    """Stream identifiers: independent families of draws within one episode."""

    MOTION_RADIUS = 1   # Box-Muller first uniform of the Brownian increments
    MOTION_ANGLE = 2    # Box-Muller second uniform
    PHOTONS = 3         # photon counts at the scan points


def _mix(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    z = x + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


_MASK = (1 << 64) - 1


def _mix_int(x: int) -> int:
    """:func:`_mix` on a Python int: the same bits, without numpy's per-call overhead."""
    z = (x + 0x9E3779B97F4A7C15) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def _scalar(value: ArrayLike) -> int | None:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        if value < 0:
            raise ValueError(f"random stream coordinates must be non-negative, got {value!r}")
        return int(value)
    array = np.asarray(value)
    if array.ndim == 0 and array.dtype.kind in "iu":
        return _scalar(int(array))
    return None


def _as_u64(value: ArrayLike) -> NDArray[np.uint64]:
    array = np.asarray(value)
    if array.dtype.kind == "u":
        return array.astype(np.uint64, copy=False)
    if array.dtype.kind in "ib" and (array < 0).any():
        raise ValueError(f"random stream coordinates must be non-negative, got {value!r}")
    return array.astype(np.uint64)


def uniform(seed: ArrayLike, stream: int, step: ArrayLike, index: ArrayLike) -> NDArray[np.float64]:
    """Uniform draws in (0, 1), one per broadcast element of ``(seed, step, index)``.

    Args:
        seed: Episode seed(s), non-negative integers.
        stream: One of the :class:`Stream` identifiers.
        step: Time step(s) k.
        index: Index within the step (scan point, axis).

    Returns:
        float64 array with the broadcast shape of the inputs.
    """
    seed_int, step_int = _scalar(seed), _scalar(step)
    with np.errstate(over="ignore"):
        if seed_int is not None and step_int is not None:
            # One scan of one episode: hash the scalar prefix in Python ints (same bits).
            prefix = _mix_int(_mix_int(_mix_int(seed_int) ^ int(stream)) ^ step_int)
            h = _mix(np.uint64(prefix) ^ _as_u64(index))
        else:
            h = _mix(_as_u64(seed))
            h = _mix(h ^ _as_u64(stream))
            h = _mix(h ^ _as_u64(step))
            h = _mix(h ^ _as_u64(index))
    # (i + 0.5) / 2^52 for the top 52 bits i: exact in float64, strictly inside (0, 1).
    return ((h >> _S12).astype(np.float64) + 0.5) * _TWO_TO_MINUS_52


def standard_normal(seed: ArrayLike, step: ArrayLike, index: ArrayLike) -> NDArray[np.float64]:
    """Standard normal draws for the motion streams (Box-Muller on two uniforms)."""
    u1 = uniform(seed, Stream.MOTION_RADIUS, step, index)
    u2 = uniform(seed, Stream.MOTION_ANGLE, step, index)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)

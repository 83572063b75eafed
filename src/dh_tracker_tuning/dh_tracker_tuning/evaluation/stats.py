"""Summary statistics of tracking times: intervals and the paper's histogram bins."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats as _st

__all__ = ["TimeSummary", "histogram_edges", "mean_interval", "summarize_times",
           "wilson_interval"]


def mean_interval(values: ArrayLike, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): Student-t interval of the mean (n >= 2; n = 1 gives NaN bounds)."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("mean_interval of no values; expected at least one")
    m = float(np.mean(x))
    if x.size < 2:
        return m, math.nan, math.nan
    half = float(_st.t.ppf(0.5 + confidence / 2, x.size - 1) * np.std(x, ddof=1)
                 / math.sqrt(x.size))
    return m, m - half, m + half


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion."""
    if n <= 0:
        raise ValueError(f"n = {n}; expected at least one trial")
    z = float(_st.norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def histogram_edges(tau_s: float, t_max_s: float = 30.0, width_s: float = 5.0
                    ) -> NDArray[np.float64]:
    """The paper's Fig. 5(b) bins: [0, tau) ("not tracked"), then [tau, 5), [5, 10), ...,
    up to t_max (the last bin closed; the paper does not print its edges: 5 s bins read off
    the figure's 0-30 s axis)."""
    if not (0 < tau_s < t_max_s):
        raise ValueError(f"tau_s = {tau_s}; expected 0 < tau < t_max = {t_max_s}")
    inner = np.arange(width_s, t_max_s, width_s)
    return np.concatenate([[0.0, tau_s], inner[inner > tau_s], [t_max_s]])


@dataclass(frozen=True)
class TimeSummary:
    """Tracking times of N runs summarised."""

    n: int
    mean_s: float
    mean_low_s: float
    mean_high_s: float
    median_s: float
    std_s: float
    full_fraction: float
    full_low: float
    full_high: float
    edges_s: tuple[float, ...]
    counts: tuple[int, ...]

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def summarize_times(times_s: ArrayLike, t_max_s: float, tau_s: float,
                    period_s: float = 5e-4) -> TimeSummary:
    """Mean with a 95 % interval, median, std, full-length fraction (T >= t_max - one scan,
    Wilson interval) and histogram counts in :func:`histogram_edges` bins."""
    t = np.asarray(times_s, dtype=float).ravel()
    m, lo, hi = mean_interval(t)
    full = int(np.sum(t >= t_max_s - 0.5 * period_s))
    flo, fhi = wilson_interval(full, t.size)
    edges = histogram_edges(tau_s, t_max_s)
    counts, _ = np.histogram(np.minimum(t, t_max_s), bins=edges)
    return TimeSummary(int(t.size), m, lo, hi, float(np.median(t)),
                       float(np.std(t, ddof=1)) if t.size > 1 else 0.0, full / t.size,
                       flo, fhi, tuple(float(e) for e in edges), tuple(int(c) for c in counts))

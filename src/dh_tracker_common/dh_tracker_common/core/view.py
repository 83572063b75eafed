"""What a viewer draws, as plain data: markers, trails and a colour ramp (no ROS).

The viewer nodes (``dh_tracker_control``'s tracker side, ``dh_tracker_sim``'s ground truth)
build :class:`Marker` lists here and turn them into ``visualization_msgs/MarkerArray`` in
:mod:`dh_tracker_common.markers`. Positions come in metres (SI, as on the wire) and are
drawn multiplied by a display scale: a 3D view's camera cannot come close enough to see
a 400 nm scan circle in metres, so the default draws 1 um as 1 display unit.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .validation import check_range

__all__ = ["DISPLAY_UNITS_PER_M", "KINDS", "Marker", "Trail", "ViewSettings",
           "count_colours", "lobe_split", "peak_points"]

#: the default display scale: 1 um is drawn as 1 display unit (metre of the 3D view)
DISPLAY_UNITS_PER_M = 1e6

#: marker kinds (visualization_msgs/Marker types) a viewer uses
KINDS = ("line_strip", "sphere", "sphere_list", "line_list", "text")

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class ViewSettings:
    """Settings every viewer shares (validated once).

    Attributes:
        display_rate_hz: display rate: markers published per second, Hz.
        trail_s: length of a trail, s (display_rate_hz x trail_s points).
        units_per_m: display scale, display units per metre.
    """

    display_rate_hz: float = 30.0
    trail_s: float = 5.0
    units_per_m: float = DISPLAY_UNITS_PER_M

    def __post_init__(self) -> None:
        check_range("display_rate_hz", self.display_rate_hz, 0.0, 1000.0, low_open=True)
        check_range("trail_s", self.trail_s, 0.0, 3600.0)
        check_range("units_per_m", self.units_per_m, 0.0, 1e12, low_open=True)

    @property
    def trail_points(self) -> int:
        """Samples a trail keeps (at least 2, so that a line can be drawn)."""
        return max(2, int(math.ceil(self.display_rate_hz * self.trail_s)))


@dataclass(frozen=True)
class Marker:
    """One marker in display units: what ``visualization_msgs/Marker`` needs.

    ``points`` (n x 3) and ``colours`` (n x 4, or None for ``colour`` everywhere) are for the
    list kinds; ``position`` places a sphere or a text; ``scale`` is the line width (x) or
    the sphere diameter (x, y, z) or the text height (z), in display units.
    """

    ns: str
    id: int
    kind: str
    colour: RGBA
    scale: tuple[float, float, float]
    points: NDArray[np.float64] | None = None
    colours: NDArray[np.float64] | None = None
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    text: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"marker kind = {self.kind!r}; expected one of {', '.join(KINDS)}")


class Trail:
    """The last ``length`` positions (m), oldest first; a new episode clears it."""

    def __init__(self, length: int) -> None:
        self._points: deque[tuple[float, float, float]] = deque(maxlen=max(2, int(length)))

    def append(self, xyz_m: Sequence[float]) -> None:
        x, y, z = (float(v) for v in xyz_m)
        if all(math.isfinite(v) for v in (x, y, z)):
            self._points.append((x, y, z))

    def clear(self) -> None:
        self._points.clear()

    def __len__(self) -> int:
        return len(self._points)

    def points_m(self) -> NDArray[np.float64]:
        """The positions, shape (n, 3), m."""
        return np.array(self._points, dtype=float).reshape(-1, 3)


def count_colours(counts: ArrayLike, alpha: float = 1.0) -> NDArray[np.float64]:
    """RGBA per point, from dark blue (0 counts) through green to yellow (the scan's
    maximum): a perceptually ordered ramp close to viridis, without matplotlib.

    Returns:
        shape (n, 4), each channel in [0, 1].
    """
    c = np.asarray(counts, dtype=float).reshape(-1)
    top = float(np.max(c)) if c.size else 0.0
    t = c / top if top > 0 else np.zeros_like(c)
    # viridis at 0, 0.5, 1: (0.267, 0.005, 0.329), (0.128, 0.567, 0.551), (0.993, 0.906, 0.144)
    stops = np.array([[0.267, 0.005, 0.329], [0.128, 0.567, 0.551], [0.993, 0.906, 0.144]])
    rgb = np.stack([np.interp(t, [0.0, 0.5, 1.0], stops[:, i]) for i in range(3)], axis=-1)
    return np.concatenate([rgb, np.full((c.size, 1), float(alpha))], axis=-1)


def peak_points(counts: ArrayLike, angles_rad: ArrayLike,
                min_peak_separation_rad: float = math.pi / 4) -> tuple[int, int] | None:
    """Indexes of the two scan points the halves estimator takes for the two lobes: the
    peak-count point, and the highest point at least ``min_peak_separation_rad`` away
    around the circle (the rule of ``dh_tracker_control.core.tracker.estimate``, whose
    theta_hat is the direction of the line through them). None for a scan without
    photons or with fewer than 2 points."""
    c = np.asarray(counts, dtype=np.int64).reshape(-1)
    a = np.asarray(angles_rad, dtype=float).reshape(-1)
    if c.size < 2 or c.size != a.size or int(c.sum()) <= 0:
        return None
    first = int(np.argmax(c))
    gap = np.abs(np.mod(a - a[first] + np.pi, 2.0 * np.pi) - np.pi)
    allowed = gap >= min_peak_separation_rad - 1e-12
    if not allowed.any():
        return None
    second = int(np.argmax(np.where(allowed, c, -1)))
    return first, second


def lobe_split(counts: ArrayLike, angles_rad: ArrayLike,
               peaks: tuple[int, int]) -> tuple[int, int]:
    """Counts on each lobe's side of the scan: the circle cut by the perpendicular
    bisector of the two peak points, so each point counts for the nearer peak (a point
    exactly between them counts for neither)."""
    c = np.asarray(counts, dtype=np.int64).reshape(-1)
    a = np.asarray(angles_rad, dtype=float).reshape(-1)
    p1, p2 = (np.array([math.cos(a[i]), math.sin(a[i])]) for i in peaks)
    xy = np.stack([np.cos(a), np.sin(a)], axis=-1)
    d1 = np.sum((xy - p1) ** 2, axis=-1)
    d2 = np.sum((xy - p2) ** 2, axis=-1)
    tol = 1e-12
    return int(c[d1 < d2 - tol].sum()), int(c[d2 < d1 - tol].sum())

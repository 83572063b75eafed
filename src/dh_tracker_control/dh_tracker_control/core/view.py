"""The tracker side of the live view, as plain data (no ROS): what the tracker sees.

From the newest photon scan and tracker estimate at each display tick: the scan centre
with its trail, the scan's n points coloured by their counts, the two scan points the
halves estimator takes for the two lobes (and the line through them, at theta_hat), the
commanded position, and a text with the time, lock state and counts. Nothing here needs
the ground truth, so it serves a hardware run as well as a simulated one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_common.core.view import (
    Marker,
    Trail,
    ViewSettings,
    count_colours,
    lobe_split,
    peak_points,
)

__all__ = ["LOCK_STATES", "LoopSummary", "ScanView", "TrackerView", "summarise_loop_timing"]

#: TrackerEstimate.lock_state names, by value
LOCK_STATES = ("acquiring", "locked", "lost")

CENTRE = (0.95, 0.45, 0.10, 1.0)        # orange: scan centre and its trail
LOBE = (0.90, 0.10, 0.60, 1.0)          # magenta: the two inferred lobes
COMMAND = (1.0, 1.0, 1.0, 0.9)          # white: the command answering the scan
TEXT = (1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class ScanView:
    """One photon scan and (when it arrived) the estimate answering it, in SI units."""

    stamp_s: float
    scan_index: int
    episode_index: int
    centre_m: tuple[float, float, float]
    radius_m: float
    angles_rad: NDArray[np.float64]
    counts: NDArray[np.int64]
    lock_state: int | None = None
    theta_hat_rad: float | None = None
    command_m: tuple[float, float, float] | None = None
    dwell_time_s: float = 0.0

    @property
    def period_s(self) -> float:
        """Scan period: n points x dwell time, s."""
        return len(self.angles_rad) * self.dwell_time_s


@dataclass(frozen=True)
class LoopSummary:
    """One LoopTiming batch in three numbers a plot can show."""

    delay_scans: float          #: mean of (scan index - index of the command that positioned it)
    miss_fraction: float        #: deadline misses / scans in the batch
    min_slack_s: float          #: smallest slack of the batch, s (NaN: none arrived)


def summarise_loop_timing(first_scan_index: int, command_scan_index: ArrayLike,
                          deadline_missed: ArrayLike, slack_s: ArrayLike) -> LoopSummary:
    """Mean delay (scans with a command only), deadline-miss fraction and smallest slack
    of one LoopTiming batch."""
    cmd = np.asarray(command_scan_index, dtype=np.int64).reshape(-1)
    missed = np.asarray(deadline_missed, dtype=bool).reshape(-1)
    slack = np.asarray(slack_s, dtype=float).reshape(-1)
    k = first_scan_index + np.arange(cmd.size)
    have = cmd >= 0
    delay = float(np.mean(k[have] - cmd[have])) if have.any() else math.nan
    finite = slack[np.isfinite(slack)]
    return LoopSummary(delay, float(missed.mean()) if missed.size else math.nan,
                       float(finite.min()) if finite.size else math.nan)


class TrackerView:
    """Markers of the tracker side; :meth:`update` once per display tick."""

    def __init__(self, settings: ViewSettings, min_peak_separation_rad: float = math.pi / 4):
        self.settings = settings
        self.min_peak_separation_rad = float(min_peak_separation_rad)
        self.trail = Trail(settings.trail_points)
        self._episode: int | None = None
        self._last_index: int | None = None
        self._t0_s = 0.0

    def update(self, scan: ScanView) -> list[Marker]:
        """Append the scan centre to the trail (a new episode clears it) and return every
        marker for this scan."""
        if scan.episode_index != self._episode:
            self.trail.clear()
            self._episode = scan.episode_index
            # the episode's time from its first scan seen here (scan_index scans ago)
            self._t0_s = scan.stamp_s - scan.scan_index * scan.period_s
        if scan.scan_index != self._last_index:
            self.trail.append(scan.centre_m)
            self._last_index = scan.scan_index
        return self.markers(scan)

    def lobe_counts(self, scan: ScanView) -> tuple[int, int, int] | None:
        """(counts on lobe 1's side, on lobe 2's side, total) of the scan, lobe 1 the
        peak-count point's; None when the scan has no photons."""
        peaks = peak_points(scan.counts, scan.angles_rad, self.min_peak_separation_rad)
        if peaks is None:
            return None
        a, b = lobe_split(scan.counts, scan.angles_rad, peaks)
        return a, b, int(np.sum(scan.counts))

    def markers(self, scan: ScanView) -> list[Marker]:
        s = self.settings.units_per_m
        r = scan.radius_m * s
        centre = np.asarray(scan.centre_m, dtype=float) * s
        angles = np.asarray(scan.angles_rad, dtype=float)
        ring = centre + r * np.stack([np.cos(angles), np.sin(angles),
                                      np.zeros_like(angles)], axis=-1)
        dot = 0.25 * r * (2 * math.pi / max(len(angles), 3))   # point size ~ spacing
        out = [
            Marker("scan_centre_trail", 0, "line_strip", CENTRE, (0.1 * r, 0.0, 0.0),
                   points=self.trail.points_m() * s),
            Marker("scan_centre", 0, "sphere", CENTRE, (0.3 * r,) * 3,
                   position=tuple(centre)),
            Marker("scan_points", 0, "sphere_list", (1.0, 1.0, 1.0, 1.0), (2 * dot,) * 3,
                   points=ring, colours=count_colours(scan.counts)),
        ]
        peaks = peak_points(scan.counts, angles, self.min_peak_separation_rad)
        if peaks is not None:
            lobes = ring[list(peaks)]
            out.append(Marker("lobes", 0, "sphere_list", LOBE, (4 * dot,) * 3, points=lobes))
            out.append(Marker("lobe_axis", 0, "line_list", LOBE, (0.05 * r, 0.0, 0.0),
                              points=lobes))
        if scan.command_m is not None:
            out.append(Marker("command", 0, "sphere", COMMAND, (0.2 * r,) * 3,
                              position=tuple(np.asarray(scan.command_m) * s)))
        out.append(Marker("tracker_text", 0, "text", TEXT, (0.0, 0.0, 0.5 * r),
                          position=(centre[0], centre[1] - 2.0 * r, centre[2]),
                          text=self.text(scan, scan.stamp_s - self._t0_s)))
        return out

    @staticmethod
    def text(scan: ScanView, t_s: float) -> str:
        state = ("no estimate" if scan.lock_state is None else
                 LOCK_STATES[scan.lock_state] if 0 <= scan.lock_state < len(LOCK_STATES)
                 else f"state {scan.lock_state}")
        line = (f"t = {t_s:.3f} s  scan {scan.scan_index}  {state}  "
                f"{int(np.sum(scan.counts))} counts")
        if scan.theta_hat_rad is not None:
            line += f"  theta = {math.degrees(scan.theta_hat_rad):+.0f} deg"
        return line

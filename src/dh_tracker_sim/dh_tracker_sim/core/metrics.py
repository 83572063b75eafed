"""Episode metrics of the paper, Sec. IV: T_track, E_xy, E_xyz, per-axis MAE, counts, tau."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["EpisodeMetrics", "MetricsAccumulator", "first_passage_time_s"]

Array = NDArray[np.float64]


def first_passage_time_s(lobe_radius_nm: ArrayLike, diffusion_um2_per_s: ArrayLike) -> Array:
    """Eq. (9): tau = R^2 / (6 D), s (R in nm, D in um^2/s)."""
    radius_um = np.asarray(lobe_radius_nm, dtype=float) * 1e-3
    return radius_um**2 / (6.0 * np.asarray(diffusion_um2_per_s, dtype=float))


@dataclass(frozen=True)
class EpisodeMetrics:
    """Per-episode results, each array of shape ``(B,)``.

    Errors and counts are averaged over the tracked part of the episode: the scans before
    the first one whose centre was farther than gamma from the particle.
    """

    tracking_time_s: Array      #: T_track, s (the duration if never lost)
    lost: NDArray[np.bool_]     #: loss happened before the end of the episode
    tracked_scans: NDArray[np.int64]
    error_xy_nm: Array          #: E_xy, mean lateral distance, nm
    error_xyz_nm: Array         #: E_xyz, mean 3D distance, nm
    mae_nm: Array               #: shape (B, 3): mean |x_s - x_p| per axis, nm
    mean_counts_per_scan: Array #: C-bar, counts
    count_rate_kcps: Array      #: mean detected count rate, kilocounts/s
    signal_kcps_per_lobe: Array #: (C-bar - n N_B) / 2 * rate, kilocounts/s

    def summary(self) -> dict[str, float]:
        """Means over the batch, for printing."""
        return {
            "tracking_time_s": float(np.mean(self.tracking_time_s)),
            "lost_fraction": float(np.mean(self.lost)),
            "error_xy_nm": float(np.nanmean(self.error_xy_nm)),
            "error_xyz_nm": float(np.nanmean(self.error_xyz_nm)),
            "mae_x_nm": float(np.nanmean(self.mae_nm[:, 0])),
            "mae_y_nm": float(np.nanmean(self.mae_nm[:, 1])),
            "mae_z_nm": float(np.nanmean(self.mae_nm[:, 2])),
            "mean_counts_per_scan": float(np.nanmean(self.mean_counts_per_scan)),
            "count_rate_kcps": float(np.nanmean(self.count_rate_kcps)),
            "signal_kcps_per_lobe": float(np.nanmean(self.signal_kcps_per_lobe)),
        }


class MetricsAccumulator:
    """Running sums over scans, so long batches need O(B) memory.

    Call :meth:`add` once per scan with that scan's tracking error and counts; rows whose
    error exceeds ``gamma_nm`` are marked lost and stop accumulating.
    """

    def __init__(self, batch: int, gamma_nm: float) -> None:
        self.gamma_nm = float(gamma_nm)
        self.alive = np.ones(batch, dtype=bool)
        self.tracked = np.zeros(batch, dtype=np.int64)
        self._sum_xy = np.zeros(batch)
        self._sum_xyz = np.zeros(batch)
        self._sum_abs = np.zeros((batch, 3))
        self._sum_counts = np.zeros(batch)

    def add(self, error_nm: ArrayLike, total_counts: ArrayLike) -> NDArray[np.bool_]:
        """Account one scan; returns the rows still tracked after it.

        Args:
            error_nm: x_s - x_p for this scan, shape ``(B, 3)``, nm.
            total_counts: total counts of this scan, shape ``(B,)``.
        """
        error = np.asarray(error_nm, dtype=float)
        xy = np.hypot(error[:, 0], error[:, 1])
        xyz = np.sqrt(xy**2 + error[:, 2] ** 2)
        self.alive &= xyz <= self.gamma_nm
        w = self.alive
        self.tracked += w
        self._sum_xy += np.where(w, xy, 0.0)
        self._sum_xyz += np.where(w, xyz, 0.0)
        self._sum_abs += np.where(w[:, None], np.abs(error), 0.0)
        self._sum_counts += np.where(w, np.asarray(total_counts, dtype=float), 0.0)
        return self.alive

    def add_one(self, ex_nm: float, ey_nm: float, ez_nm: float, total_counts: float) -> bool:
        """Account one scan of a single-row accumulator: what :meth:`add` does with one row,
        the same IEEE operations in the same order on Python floats (the same hypot: numpy's
        on scalars), bit for bit, without building arrays (4 us against 23 us for add of
        one row made from a tuple, at per-thread floor 16 M photon samples/s: the lockstep
        supervisor accounts every scan this way); returns whether the row is still tracked.

        Args:
            ex_nm, ey_nm, ez_nm: x_s - x_p for this scan, nm.
            total_counts: total counts of this scan.
        """
        if self.alive.shape != (1,):
            raise ValueError("add_one needs an accumulator of one row")
        if not self.alive[0]:
            return False
        xy = float(np.hypot(ex_nm, ey_nm))
        xyz = math.sqrt(xy * xy + ez_nm * ez_nm)
        if not xyz <= self.gamma_nm:
            self.alive[0] = False
            return False
        self.tracked[0] += 1
        self._sum_xy[0] += xy
        self._sum_xyz[0] += xyz
        sums = self._sum_abs[0]
        sums[0] += abs(ex_nm)
        sums[1] += abs(ey_nm)
        sums[2] += abs(ez_nm)
        self._sum_counts[0] += float(total_counts)
        return True

    def add_scans(self, error_nm: ArrayLike, total_counts: ArrayLike) -> bool:
        """Account S consecutive scans of a single-row accumulator at once (what S calls
        of :meth:`add` do, the sums in numpy's order: equal to ~1e-15 relative); returns
        whether the row is still tracked.

        Args:
            error_nm: x_s - x_p of each scan, shape ``(S, 3)``, nm.
            total_counts: total counts of each scan, shape ``(S,)``.
        """
        if self.alive.shape != (1,):
            raise ValueError("add_scans needs an accumulator of one row")
        if not self.alive[0]:
            return False
        error = np.asarray(error_nm, dtype=float).reshape(-1, 3)
        xy = np.hypot(error[:, 0], error[:, 1])
        xyz = np.sqrt(xy**2 + error[:, 2] ** 2)
        beyond = np.flatnonzero(~(xyz <= self.gamma_nm))
        n = int(beyond[0]) if beyond.size else error.shape[0]
        if beyond.size:
            self.alive[0] = False
        self.tracked[0] += n
        self._sum_xy[0] += xy[:n].sum()
        self._sum_xyz[0] += xyz[:n].sum()
        self._sum_abs[0] += np.abs(error[:n]).sum(axis=0)
        self._sum_counts[0] += np.asarray(total_counts, dtype=float)[:n].sum()
        return bool(self.alive[0])

    def result(self, period_s: float, n_points: ArrayLike,
               background_counts: ArrayLike) -> EpisodeMetrics:
        """Metrics of the episodes so far."""
        n = np.maximum(self.tracked, 1)
        empty = self.tracked == 0
        mean_counts = np.where(empty, np.nan, self._sum_counts / n)
        rate_khz = 1e-3 / period_s
        signal = (mean_counts - np.asarray(n_points) * np.asarray(background_counts)) / 2.0
        return EpisodeMetrics(
            tracking_time_s=self.tracked * period_s,
            lost=~self.alive.copy(),
            tracked_scans=self.tracked.copy(),
            error_xy_nm=np.where(empty, np.nan, self._sum_xy / n),
            error_xyz_nm=np.where(empty, np.nan, self._sum_xyz / n),
            mae_nm=np.where(empty[:, None], np.nan, self._sum_abs / n[:, None]),
            mean_counts_per_scan=mean_counts,
            count_rate_kcps=mean_counts * rate_khz,
            signal_kcps_per_lobe=signal * rate_khz,
        )

"""The ground-truth side of the live view, as plain data (no ROS).

At each display tick: the particle (its true position) with a trail, the error vector
from the scan centre to the particle, and a text with the tracking time T and the mean
lateral error E_xy so far. Between the supervisor's results these are running values
over the display samples (a 30 Hz sample of the 2 kHz episode, so close to, not equal
to, the supervisor's T_track and E_xy); once the episode's result arrives the text shows
the result's values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dh_tracker_common.core.view import Marker, Trail, ViewSettings

from .physics import brownian_trajectory_nm

__all__ = ["EpisodeSummary", "ScanHead", "SimView", "TruthFromSeed", "TruthSample"]

PARTICLE = (0.20, 0.80, 1.0, 1.0)       # cyan: the particle and its trail
ERROR = (1.0, 0.25, 0.25, 0.9)          # red: scan centre -> particle
TEXT = (0.7, 0.95, 1.0, 1.0)


@dataclass(frozen=True)
class TruthSample:
    """The particle's true position and the scan centre at one scan, m."""

    stamp_s: float
    particle_m: tuple[float, float, float]
    centre_m: tuple[float, float, float] | None = None
    radius_m: float = 0.0

    @property
    def error_m(self) -> tuple[float, float, float] | None:
        """particle - scan centre per axis, m (None without a scan centre)."""
        if self.centre_m is None:
            return None
        p, c = self.particle_m, self.centre_m
        return (p[0] - c[0], p[1] - c[1], p[2] - c[2])


@dataclass(frozen=True)
class EpisodeSummary:
    """The supervisor's result of an episode, as the text shows it."""

    episode_index: int
    tracking_time_s: float
    error_xy_m: float
    lost: bool


class SimView:
    """Markers of the ground-truth side; :meth:`start` at each episode, :meth:`update`
    once per display tick."""

    def __init__(self, settings: ViewSettings, gamma_m: float = 500e-9,
                 default_radius_m: float = 200e-9) -> None:
        self.settings = settings
        self.gamma_m = float(gamma_m)
        self.default_radius_m = float(default_radius_m)
        self.trail = Trail(settings.trail_points)
        self.start(None)

    def start(self, episode_index: int | None, start_s: float | None = None) -> None:
        """A new episode: clear the trail and the running values."""
        self.trail.clear()
        self.episode_index = episode_index
        self.start_s = start_s
        self._last_s = start_s
        self.lost_at_s: float | None = None
        self._sum_xy = 0.0
        self._n = 0
        self.result: EpisodeSummary | None = None

    def finish(self, result: EpisodeSummary) -> None:
        self.result = result

    def update(self, sample: TruthSample) -> list[Marker]:
        self.trail.append(sample.particle_m)
        if self.start_s is None:
            self.start_s = sample.stamp_s
        self._last_s = sample.stamp_s
        err = sample.error_m
        if err is not None and self.lost_at_s is None:
            if math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2) > self.gamma_m:
                self.lost_at_s = sample.stamp_s
            else:
                self._sum_xy += math.hypot(err[0], err[1])
                self._n += 1
        return self.markers(sample)

    @property
    def tracking_time_s(self) -> float:
        """Time from the episode's start to the first display sample beyond gamma (to the
        newest sample while none is), s."""
        if self.start_s is None or self._last_s is None:
            return 0.0
        end = self.lost_at_s if self.lost_at_s is not None else self._last_s
        return max(0.0, end - self.start_s)

    @property
    def error_xy_m(self) -> float:
        """Mean lateral distance over the tracked display samples, m (NaN before any)."""
        return self._sum_xy / self._n if self._n else math.nan

    def markers(self, sample: TruthSample) -> list[Marker]:
        s = self.settings.units_per_m
        r = (sample.radius_m or self.default_radius_m) * s
        p = tuple(np.asarray(sample.particle_m, dtype=float) * s)
        out = [
            Marker("particle_trail", 0, "line_strip", PARTICLE, (0.08 * r, 0.0, 0.0),
                   points=self.trail.points_m() * s),
            Marker("particle", 0, "sphere", PARTICLE, (0.35 * r,) * 3, position=p),
        ]
        if sample.centre_m is not None:
            c = np.asarray(sample.centre_m, dtype=float) * s
            out.append(Marker("error", 0, "line_list", ERROR, (0.04 * r, 0.0, 0.0),
                              points=np.array([c, p])))
        out.append(Marker("sim_text", 0, "text", TEXT, (0.0, 0.0, 0.5 * r),
                          position=(p[0], p[1] + 2.0 * r, p[2]), text=self.text(sample)))
        return out

    def text(self, sample: TruthSample) -> str:
        if self.result is not None:
            r = self.result
            return (f"episode {r.episode_index}: T_track = {r.tracking_time_s:.3f} s  "
                    f"E_xy = {r.error_xy_m * 1e9:.0f} nm  {'lost' if r.lost else 'tracked'}")
        err = sample.error_m
        now = ("" if err is None else
               f"  |e_xy| = {math.hypot(err[0], err[1]) * 1e9:.0f} nm"
               f"  e_z = {err[2] * 1e9:+.0f} nm")
        state = "lost" if self.lost_at_s is not None else "tracking"
        exy = self.error_xy_m
        mean = "" if math.isnan(exy) else f"  E_xy ~ {exy * 1e9:.0f} nm"
        return f"T ~ {self.tracking_time_s:.3f} s ({state}){mean}{now}"


@dataclass(frozen=True)
class ScanHead:
    """A scan's stamp, indices, centre (m) and radius (m): what the view needs of it."""

    stamp_ns: int
    scan_index: int
    episode_index: int
    centre_m: tuple[float, float, float]
    radius_m: float


class TruthFromSeed:
    """The particle's true path regenerated from its episode's seed, as the simulated
    instrument draws it (the supervisor's ``truth_from_seed``): the particle starts at
    scan 0's centre and follows ``brownian_trajectory_nm(seed, ...)``. Used in real time,
    where subscribing to particle/ground_truth would make the instrument publish it.
    """

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self._starts: dict[int, tuple[int, float, float]] = {}
        self._first_centre: dict[int, tuple[float, float, float]] = {}
        self._paths: dict[int, np.ndarray] = {}

    def start(self, episode_index: int, seed: int, diffusion_m2_per_s: float,
              duration_s: float) -> None:
        """An episode's START event (seed, D in m^2/s, planned duration in s)."""
        self._starts[episode_index] = (int(seed), float(diffusion_m2_per_s), float(duration_s))

    def scan(self, head: ScanHead) -> None:
        """Note a scan (only scan 0 matters: the start position)."""
        if head.scan_index == 0:
            self._first_centre.setdefault(head.episode_index, head.centre_m)

    def position_m(self, episode_index: int, scan_index: int
                   ) -> tuple[float, float, float] | None:
        """The particle at a scan, m; None while the episode's start or scan 0 is unknown."""
        path = self._paths.get(episode_index)
        if path is None:
            if episode_index not in self._starts or episode_index not in self._first_centre:
                return None
            seed, d, duration = self._starts[episode_index]
            steps = max(1, int(round(duration * self.rate_hz)))
            start = np.array(self._first_centre[episode_index]) * 1e9
            path = brownian_trajectory_nm(seed, steps, d * 1e12, 1.0 / self.rate_hz,
                                          start_nm=start)
            self._paths = {episode_index: path}        # one episode at a time
        if not 0 <= scan_index < len(path):
            return None
        x, y, z = path[scan_index] * 1e-9
        return float(x), float(y), float(z)

"""Recorded episodes as the tuner and the batch evaluator consume them.

A closed-loop episode cannot be replayed from recorded counts (the counts depend on where the
tracker put the scan), so an episode is its seed (the photon stream) plus the particle's
trajectory. :class:`RecordedEpisodes` holds a set of them, all of one D and one scan rate;
bags (``dh_tracker_tuning.episode_bags``) are one source, the seeds' own Brownian motion
(:meth:`RecordedEpisodes.simulate`) another.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_common.core.validation import ConfigError, check_range
from dh_tracker_sim.core.physics import brownian_trajectory_nm

__all__ = ["RecordedEpisodes"]


@dataclass(frozen=True)
class RecordedEpisodes:
    """E episodes of K scans each.

    Attributes:
        seeds: seed of each episode's photon stream, ``(E,)`` uint64.
        trajectories_nm: particle position at every scan, ``(E, K, 3)``, nm, relative to the
            episode's first scan centre (``trajectories_nm[:, 0]`` is where the stage starts,
            the origin for simulated episodes).
        diffusion_um2_per_s: D of every episode, um^2/s.
        rate_hz: scan rate the trajectories were sampled at, Hz.
        sources: where each episode came from (a bag path, or ``"simulated"``), ``(E,)``.
    """

    seeds: NDArray[np.uint64]
    trajectories_nm: NDArray[np.float64]
    diffusion_um2_per_s: float
    rate_hz: float
    sources: tuple[str, ...]

    def __post_init__(self) -> None:
        seeds = np.atleast_1d(np.asarray(self.seeds))
        traj = np.asarray(self.trajectories_nm, dtype=float)
        if seeds.ndim != 1 or seeds.size == 0:
            raise ConfigError(f"seeds has shape {seeds.shape}; expected (E,) with E >= 1")
        if traj.ndim != 3 or traj.shape[0] != seeds.size or traj.shape[1] < 1 \
                or traj.shape[2] != 3:
            raise ConfigError(f"trajectories_nm has shape {traj.shape}; expected "
                              f"({seeds.size}, K >= 1, 3)")
        if not np.all(np.isfinite(traj)):
            e = int(np.argwhere(~np.isfinite(traj))[0, 0])
            raise ConfigError(f"trajectories_nm of episode {e} ({self.sources[e]}) has "
                              "non-finite positions; expected finite nm")
        if len(self.sources) != seeds.size:
            raise ConfigError(f"sources has {len(self.sources)} entries; expected {seeds.size}")
        check_range("diffusion_um2_per_s", self.diffusion_um2_per_s, 0.0, 1e3)
        check_range("rate_hz", self.rate_hz, 0.0, 1e6, low_open=True)
        object.__setattr__(self, "seeds", seeds.astype(np.uint64))
        object.__setattr__(self, "trajectories_nm", traj)
        object.__setattr__(self, "sources", tuple(str(s) for s in self.sources))

    @property
    def n_episodes(self) -> int:
        """E."""
        return int(self.seeds.size)

    @property
    def n_scans(self) -> int:
        """K, the scans of every episode."""
        return int(self.trajectories_nm.shape[1])

    @property
    def duration_s(self) -> float:
        """K / rate, s."""
        return self.n_scans / self.rate_hz

    def subset(self, index: ArrayLike) -> RecordedEpisodes:
        """The episodes at ``index`` (an index array, a slice or a boolean mask)."""
        idx = np.arange(self.n_episodes)[index]
        return RecordedEpisodes(self.seeds[idx], self.trajectories_nm[idx],
                                self.diffusion_um2_per_s, self.rate_hz,
                                tuple(self.sources[i] for i in np.atleast_1d(idx)))

    @classmethod
    def simulate(cls, seeds: ArrayLike, diffusion_um2_per_s: float, n_scans: int,
                 rate_hz: float = 2000.0) -> RecordedEpisodes:
        """The seeds' own Brownian trajectories (what the instrument draws for them)."""
        seeds = np.atleast_1d(np.asarray(seeds)).astype(np.uint64)
        traj = brownian_trajectory_nm(seeds, int(n_scans), diffusion_um2_per_s, 1.0 / rate_hz)
        return cls(seeds, traj, float(diffusion_um2_per_s), float(rate_hz),
                   ("simulated",) * seeds.size)

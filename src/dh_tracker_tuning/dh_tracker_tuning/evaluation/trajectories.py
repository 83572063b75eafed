"""Particle trajectories for the evaluation: Brownian, drift, confinement, or a file.

Every generator is a pure function of its seeds (counter-based Brownian increments of the
simulator for the Brownian part, so ``brownian`` equals the episodes' own trajectories);
all return ``(N, K, 3)`` positions in nm, starting at the origin (the stage's start).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_sim.core.physics import brownian_trajectory_nm

__all__ = ["TRAJECTORY_KINDS", "brownian", "confined", "drift", "load_trajectories",
           "make_trajectories"]

Array = NDArray[np.float64]
TRAJECTORY_KINDS = ("brownian", "drift", "confined")


def brownian(seeds: ArrayLike, n_scans: int, d_um2_per_s: float, period_s: float) -> Array:
    """The seeds' own Brownian trajectories (what the instrument draws for them)."""
    seeds = np.atleast_1d(np.asarray(seeds)).astype(np.uint64)
    return brownian_trajectory_nm(seeds, int(n_scans), d_um2_per_s, period_s)


def drift(seeds: ArrayLike, n_scans: int, d_um2_per_s: float, period_s: float,
          velocity_nm_per_s: ArrayLike = (2000.0, 0.0, 500.0)) -> Array:
    """Brownian motion plus a constant drift v t (nm/s per axis)."""
    base = brownian(seeds, n_scans, d_um2_per_s, period_s)
    t = np.arange(int(n_scans)) * period_s
    return base + t[None, :, None] * np.asarray(velocity_nm_per_s, dtype=float)[None, None, :]


def confined(seeds: ArrayLike, n_scans: int, d_um2_per_s: float, period_s: float,
             trap_radius_nm: float = 300.0) -> Array:
    """Diffusion in a harmonic trap (Ornstein-Uhlenbeck), stationary std ``trap_radius_nm``
    per axis, driven by the same Brownian increments as :func:`brownian`:
    x[k+1] = a x[k] + s dW[k] with a = exp(-T/tau_c), tau_c = r^2 / D (per axis), s chosen
    so the stationary variance is r^2 (the free increments dW are rescaled)."""
    free = brownian(seeds, n_scans, d_um2_per_s, period_s)
    dw = np.diff(free, axis=1)
    d_nm2 = d_um2_per_s * 1e6
    tau_c = trap_radius_nm**2 / max(d_nm2, 1e-300)
    a = np.exp(-period_s / tau_c)
    step_var = 2 * d_nm2 * period_s
    scale = np.sqrt(trap_radius_nm**2 * (1 - a * a) / step_var) if step_var > 0 else 0.0
    out = np.zeros_like(free)
    for k in range(1, free.shape[1]):
        out[:, k] = a * out[:, k - 1] + scale * dw[:, k - 1]
    return out


def make_trajectories(kind: str, seeds: ArrayLike, n_scans: int, d_um2_per_s: float,
                      period_s: float, **kwargs: float) -> Array | None:
    """``kind`` in :data:`TRAJECTORY_KINDS`; None for brownian (the seeds' own, as the
    evaluator draws them)."""
    if kind == "brownian":
        return None
    if kind == "drift":
        v = kwargs.get("velocity_nm_per_s", (2000.0, 0.0, 500.0))
        return drift(seeds, n_scans, d_um2_per_s, period_s, v)
    if kind == "confined":
        return confined(seeds, n_scans, d_um2_per_s, period_s,
                        float(kwargs.get("trap_radius_nm", 300.0)))
    raise ValueError(f"trajectories = {kind!r} is invalid; expected one of {TRAJECTORY_KINDS} "
                     "or a .npy / .csv file")


def load_trajectories(path: str | Path, n_scans: int | None = None) -> Array:
    """Positions from a file, nm, shifted so each trajectory starts at the origin.

    * ``.npy``: shape ``(N, K, 3)`` (or ``(K, 3)`` for one trajectory);
    * ``.csv``: columns ``traj, x_nm, y_nm, z_nm`` (header row), one row per scan in order.

    Raises:
        ValueError: naming the file, the shape found and the shape expected.
    """
    p = Path(path)
    if not p.exists():
        raise ValueError(f"trajectories = {str(p)!r} does not exist; expected a .npy or .csv "
                         "file of positions in nm")
    if p.suffix == ".npy":
        data = np.load(p)
        if data.ndim == 2:
            data = data[None]
    elif p.suffix == ".csv":
        rows: dict[int, list[tuple[float, float, float]]] = {}
        with p.open(newline="") as f:
            reader = csv.DictReader(f)
            need = {"traj", "x_nm", "y_nm", "z_nm"}
            if reader.fieldnames is None or not need <= set(reader.fieldnames):
                raise ValueError(f"trajectories = {str(p)!r} has columns "
                                 f"{reader.fieldnames}; expected {sorted(need)}")
            for r in reader:
                rows.setdefault(int(r["traj"]), []).append(
                    (float(r["x_nm"]), float(r["y_nm"]), float(r["z_nm"])))
        lengths = {len(v) for v in rows.values()}
        if len(lengths) != 1:
            raise ValueError(f"trajectories = {str(p)!r} has trajectories of lengths "
                             f"{sorted(lengths)}; expected equal lengths")
        data = np.array([rows[k] for k in sorted(rows)], dtype=float)
    else:
        raise ValueError(f"trajectories = {str(p)!r} has suffix {p.suffix!r}; expected .npy "
                         "or .csv")
    data = np.asarray(data, dtype=float)
    if data.ndim != 3 or data.shape[2] != 3 or data.shape[1] < 1:
        raise ValueError(f"trajectories = {str(p)!r} has shape {data.shape}; expected "
                         "(N, K, 3) positions in nm")
    if n_scans is not None and data.shape[1] < n_scans:
        raise ValueError(f"trajectories = {str(p)!r} has {data.shape[1]} scans; expected at "
                         f"least {n_scans} (t_max x rate)")
    if not np.all(np.isfinite(data)):
        raise ValueError(f"trajectories = {str(p)!r} has non-finite positions; expected "
                         "finite nm")
    return data - data[:, :1, :]

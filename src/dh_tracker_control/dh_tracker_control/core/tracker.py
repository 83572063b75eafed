"""The estimator-controller of the paper, Sec. II: error signals and eq. (8).

Sign conventions (docs/paper_study.md):

* ``e_x`` = counts on the right half (cos phi > 0) minus the left half (cos phi < 0);
  ``e_y`` = top half (sin phi > 0) minus bottom half. Points exactly on the dividing line
  count for neither half.
* ``theta_hat`` is the direction of the line through the peak-count point and the highest
  point at least ``min_peak_separation_rad`` away from it, wrapped to [-pi/2, pi/2).
* The PSF rotates as theta = -k_theta (z_p - z_focus) (eq. 4), so the axial error
  z_p - z_focus is estimated as -theta_hat / k_theta.
* Eq. (8) is applied to the scan centre that produced the counts:
  x_s[k+1] = x_s[k] + diag(s_xy k1, s_xy k2, s_z k3) [e_x, e_y, theta_hat].
  The paper prints s_xy = s_z = +1. With eq. (4) as printed, s_z = +1 drives the focus away
  from the particle; s_z = -1 is the default. s_xy depends on whether the scan circle lies
  inside or outside the lobes; see the study for the evidence behind the default.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_common.core.validation import ConfigError, check_range

__all__ = ["ESTIMATORS", "LOOP_GAIN_PER_GAIN", "ControllerConfig", "Estimate",
           "SingleScanEstimator", "compensated_command_nm", "estimate", "loop_gains_of",
           "next_command_nm"]

Array = NDArray[np.float64]

#: Estimator-controllers: the paper's half sums + peak angle, and the Poisson MAP filter.
ESTIMATORS: tuple[str, ...] = ("halves", "ml")


@dataclass(frozen=True)
class ControllerConfig:
    """Estimator and proportional controller settings.

    Attributes:
        k1_nm_per_count: gain on e_x, nm per count.
        k2_nm_per_count: gain on e_y, nm per count.
        k3_nm_per_rad: gain on theta_hat, nm per rad (the paper's k_z / k_3).
        xy_error_sign: s_xy, +1 or -1, multiplies k1 and k2.
        z_error_sign: s_z, +1 or -1, multiplies k3.
        min_peak_separation_rad: minimum angular distance between the two peaks, rad.
        rotation_rad_per_nm: k_theta the estimator assumes, rad/nm (only used to report
            z_error = -theta_hat / k_theta; the controller acts on theta_hat itself).
        estimator: ``"halves"`` (the paper's, this module) or ``"ml"`` (Poisson MAP over
            all counts filtered over scans, :mod:`.ml_tracker`; ignores k1, k2, k3, signs).
        ml_iterations, ml_velocity_gain, ml_initial_sigma_nm, ml_max_step_nm: the ML
            filter's settings (:class:`~.ml_tracker.MlSettings`).
    """

    k1_nm_per_count: float = 2.0
    k2_nm_per_count: float = 2.0
    k3_nm_per_rad: float = 62.19
    xy_error_sign: int = 1
    z_error_sign: int = -1
    min_peak_separation_rad: float = math.pi / 4
    rotation_rad_per_nm: float = 0.001
    estimator: str = "halves"
    ml_iterations: int = 3
    ml_velocity_gain: float = 0.0
    ml_initial_sigma_nm: float = 100.0
    ml_max_step_nm: float = 300.0

    def __post_init__(self) -> None:
        check_range("k1_nm_per_count", self.k1_nm_per_count, 0.0, 1e4)
        check_range("k2_nm_per_count", self.k2_nm_per_count, 0.0, 1e4)
        check_range("k3_nm_per_rad", self.k3_nm_per_rad, 0.0, 1e6)
        for name in ("xy_error_sign", "z_error_sign"):
            if getattr(self, name) not in (1, -1):
                raise ConfigError(f"{name} = {getattr(self, name)!r} is out of range; "
                                  "expected +1 or -1")
        check_range("min_peak_separation_rad", self.min_peak_separation_rad, 0.0, math.pi)
        check_range("rotation_rad_per_nm", self.rotation_rad_per_nm, 0.0, 10.0, low_open=True)
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"estimator = {self.estimator!r} is invalid; expected one of "
                              f"{ESTIMATORS}")
        check_range("ml_velocity_gain", self.ml_velocity_gain, 0.0, 1.0)
        check_range("ml_initial_sigma_nm", self.ml_initial_sigma_nm, 0.0, 1e5, low_open=True)
        check_range("ml_max_step_nm", self.ml_max_step_nm, 0.0, 1e5, low_open=True)
        if not isinstance(self.ml_iterations, int) or not 1 <= self.ml_iterations <= 50:
            raise ConfigError(f"ml_iterations = {self.ml_iterations!r} is out of range; "
                              "expected an integer in [1, 50]")

    @property
    def gains(self) -> Array:
        """Signed diagonal of eq. (8): nm per count, nm per count, nm per rad."""
        return np.array([self.xy_error_sign * self.k1_nm_per_count,
                         self.xy_error_sign * self.k2_nm_per_count,
                         self.z_error_sign * self.k3_nm_per_rad])


class Estimate(NamedTuple):
    """Error signals of one scan (each of shape ``batch``)."""

    e_x: Array          #: right minus left half, counts
    e_y: Array          #: top minus bottom half, counts
    theta_hat: Array    #: lobe angle estimate, rad, in [-pi/2, pi/2)
    total: NDArray[np.int64]  #: total counts in the scan


def _half_signs(angles: Array) -> tuple[Array, Array]:
    cos, sin = np.cos(angles), np.sin(angles)
    tol = 1e-9
    return (np.where(np.abs(cos) < tol, 0.0, np.sign(cos)),
            np.where(np.abs(sin) < tol, 0.0, np.sign(sin)))


def estimate(counts: ArrayLike, angles_rad: ArrayLike,
             min_peak_separation_rad: float = math.pi / 4) -> Estimate:
    """Error signals from one scan's counts.

    Args:
        counts: photon counts, shape ``batch + (n,)``.
        angles_rad: angle of each point, shape ``(n,)`` or ``batch + (n,)``, rad.
        min_peak_separation_rad: the second peak is searched at least this far (around the
            circle) from the first.

    Returns:
        :class:`Estimate`; ``theta_hat`` is 0 for a scan without photons.
    """
    counts = np.asarray(counts)
    if counts.dtype.kind == "u":            # uint32 off the wire: keep -1 below usable
        counts = counts.astype(np.int64)
    angles = np.broadcast_to(np.asarray(angles_rad, dtype=float), counts.shape)
    sx, sy = _half_signs(angles)
    e_x = np.sum(sx * counts, axis=-1)
    e_y = np.sum(sy * counts, axis=-1)
    total = np.sum(counts, axis=-1)

    first = np.argmax(counts, axis=-1)[..., None]
    a1 = np.take_along_axis(angles, first, axis=-1)
    gap = np.abs(np.mod(angles - a1 + np.pi, 2.0 * np.pi) - np.pi)   # circular distance
    allowed = gap >= min_peak_separation_rad - 1e-12
    second = np.argmax(np.where(allowed, counts, -1), axis=-1)[..., None]
    a2 = np.take_along_axis(angles, second, axis=-1)
    direction = np.arctan2(np.sin(a2) - np.sin(a1), np.cos(a2) - np.cos(a1))[..., 0]
    theta_hat = np.mod(direction + np.pi / 2, np.pi) - np.pi / 2
    theta_hat = np.where(total > 0, theta_hat, 0.0)
    return Estimate(e_x.astype(float), e_y.astype(float), theta_hat, total)


def next_command_nm(centre_nm: ArrayLike, est: Estimate, config: ControllerConfig) -> Array:
    """Eq. (8): the stage command answering a scan taken at ``centre_nm``.

    Args:
        centre_nm: scan centre (x, y, focal z) of the scan, shape ``batch + (3,)``, nm.

    Returns:
        commanded stage position, shape ``batch + (3,)``, nm.
    """
    signals = np.stack([est.e_x, est.e_y, est.theta_hat], axis=-1)
    return np.asarray(centre_nm, dtype=float) + config.gains * signals


#: J per axis: the loop gain a = K J of eq. (8) per unit of gain (0.24 at the paper's
#: k1 = k2 = 2 nm/count, 0.07 at its k3 = 62.19 nm/rad), for the compensated command's a
LOOP_GAIN_PER_GAIN = (0.12, 0.12, 0.07 / 62.19)


def loop_gains_of(gains: ArrayLike) -> Array:
    """The loop gain a = |K| J per axis of eq. (8) gains ``(..., 3)`` (LOOP_GAIN_PER_GAIN)."""
    return np.abs(np.asarray(gains, dtype=float)) * np.asarray(LOOP_GAIN_PER_GAIN)


def compensated_command_nm(centre_nm: ArrayLike, last_command_nm: ArrayLike, est: Estimate,
                           config: ControllerConfig, loop_gains: ArrayLike) -> Array:
    """The delay-compensated command (a Smith-predictor form of eq. 8).

    Eq. (8) commands ``u_k = c_k + K e_k`` from the scan centre ``c_k``; with a loop delay
    of m scans ``c_k`` is the command of m + 1 scans ago and the error obeys
    ``e[k+1] = (1 - a) e[k-m]`` (a = K J, the loop gain): stable, but it corrects only
    once per m + 1 scans. This law starts from the tracker's own last command instead:

        u_k = (1 - a) u_{k-1} + a c_k + K e_k

    With no delay (c_k = u_{k-1}) it is eq. (8); with a delay and ``loop_gains`` equal to
    the loop gain a per axis, a still particle's stage position obeys
    ``u_k = (1 - a) u_{k-1}`` whatever m: the correction rate of the undelayed loop.

    Args:
        centre_nm, last_command_nm: scan centre and the previous command, ``batch + (3,)``.
        loop_gains: the assumed loop gain a per axis (x, y, z), each in (0, 2).
    """
    a = np.asarray(loop_gains, dtype=float)
    signals = np.stack([est.e_x, est.e_y, est.theta_hat], axis=-1)
    return ((1.0 - a) * np.asarray(last_command_nm, dtype=float)
            + a * np.asarray(centre_nm, dtype=float) + config.gains * signals)


class SingleScanEstimator:
    """:func:`estimate` and :func:`next_command_nm` for one scan, in Python floats and ints.

    For one scan of n ~ 15-70 points numpy's per-call overhead dominates (~40 us); this
    computes the same numbers element by element (~5-10 us). Everything that depends only
    on the angles (half-plane signs, cos and sin of each angle, which points lie far enough
    from each possible first peak) is computed once per angle set with the batch path's
    numpy expressions; per scan only sums, comparisons and one arctan2 remain, the latter
    through the same numpy ufuncs as :func:`estimate`. The results equal :func:`estimate`'s
    (e_x, e_y and total are sums of integers, exact in any order); test/core/test_fastpath.py
    checks it.
    """

    def __init__(self, min_peak_separation_rad: float = math.pi / 4) -> None:
        self._min_sep = float(min_peak_separation_rad)
        self._angles: tuple[float, ...] = ()

    def _tables(self, angles: Sequence[float]) -> None:
        key = tuple(angles)
        if key == self._angles:
            return
        a = np.asarray(key, dtype=float)
        sx, sy = _half_signs(a)
        self._sx, self._sy = sx.tolist(), sy.tolist()
        self._cos, self._sin = np.cos(a).tolist(), np.sin(a).tolist()
        gap = np.abs(np.mod(a[None, :] - a[:, None] + np.pi, 2.0 * np.pi) - np.pi)
        self._allowed = (gap >= self._min_sep - 1e-12).tolist()   # [first][j]
        self._angles = key

    def estimate(self, counts: Sequence[int], angles: Sequence[float]) -> Estimate:
        """:func:`estimate` of one scan; fields are Python floats (``total`` an int)."""
        n = len(counts)
        if n == 0:
            raise ValueError("a scan of 0 points; expected at least one count")
        if len(angles) != n:
            raise ValueError(f"{len(angles)} angles for {n} counts; expected one per count")
        self._tables(angles)
        c = [int(v) for v in counts]
        sx, sy = self._sx, self._sy
        e_x = sx[0] * c[0]
        e_y = sy[0] * c[0]
        for i in range(1, n):
            e_x += sx[i] * c[i]
            e_y += sy[i] * c[i]
        total = sum(c)
        first = c.index(max(c))
        row = self._allowed[first]
        masked = [v if ok else -1 for v, ok in zip(c, row, strict=True)]
        second = masked.index(max(masked))
        if total > 0:
            direction = np.arctan2(self._sin[second] - self._sin[first],
                                   self._cos[second] - self._cos[first])
            theta_hat = float(np.mod(direction + np.pi / 2, np.pi) - np.pi / 2)
        else:
            theta_hat = 0.0
        return Estimate(float(e_x), float(e_y), theta_hat, total)

    @staticmethod
    def command_nm(centre_nm: Sequence[float], est: Estimate,
                   gains: Sequence[float]) -> list[float]:
        """:func:`next_command_nm` for one scan; ``gains`` is ``ControllerConfig.gains``."""
        signals = (est.e_x, est.e_y, est.theta_hat)
        return [float(c) + float(g) * float(s)
                for c, g, s in zip(centre_nm, gains, signals, strict=True)]

    @staticmethod
    def compensated_command_nm(centre_nm: Sequence[float], last_command_nm: Sequence[float],
                               est: Estimate, gains: Sequence[float],
                               loop_gains: Sequence[float]) -> list[float]:
        """:func:`compensated_command_nm` for one scan (the same operations in order)."""
        signals = (est.e_x, est.e_y, est.theta_hat)
        return [(1.0 - a) * u + a * c + g * s for c, u, g, s, a in
                zip(centre_nm, last_command_nm, gains, signals, loop_gains, strict=True)]

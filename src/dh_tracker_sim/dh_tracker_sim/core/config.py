"""Frozen, validated configuration of the simulated instrument and stage.

Lengths are in nanometres, times in seconds, diffusion coefficients in um^2/s, as their
names say. Every value is checked once, here; an out-of-range value raises
:class:`~dh_tracker_common.core.validation.ConfigError` naming the parameter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dh_tracker_common.core.validation import check_int_range, check_range

__all__ = [
    "DEFAULT_ROTATION_RAD_PER_NM",
    "PAPER_ROTATION_RAD_PER_NM",
    "MotionConfig",
    "PsfConfig",
    "ScanConfig",
    "StageConfig",
]

#: k_theta as printed in the paper (Sec. III): 0.1 rad/nm. See docs/paper_study.md.
PAPER_ROTATION_RAD_PER_NM = 0.1
#: k_theta used by default: the paper's 0.1 read as rad per 100 nm (docs/paper_study.md).
DEFAULT_ROTATION_RAD_PER_NM = 0.001

# Poisson draws use inverse-transform sampling, which needs exp(-lambda) > 0 in float64.
# Two overlapping lobes plus background stay far below this with these caps.
MAX_PEAK_COUNTS = 300.0
MAX_BACKGROUND_COUNTS = 50.0


@dataclass(frozen=True)
class PsfConfig:
    """Double-helix PSF, eqs. (2)-(4): two Gaussian lobes rotating with defocus.

    Attributes:
        peak_counts: G, expected photon counts at a lobe centre per scan point, counts.
        lobe_radius_nm: R, distance from the particle to each lobe centre, nm.
        lobe_sigma_nm: sigma_DH, standard deviation of each lobe, nm.
        rotation_rad_per_nm: k_theta in theta = -k_theta (z_p - z_focus), rad/nm.
        background_counts: N_B, expected background counts per scan point, counts.
    """

    peak_counts: float = 22.565
    lobe_radius_nm: float = 971.9
    lobe_sigma_nm: float = 200.0
    rotation_rad_per_nm: float = DEFAULT_ROTATION_RAD_PER_NM
    background_counts: float = 1.0

    def __post_init__(self) -> None:
        check_range("peak_counts", self.peak_counts, 0.0, MAX_PEAK_COUNTS)
        check_range("lobe_radius_nm", self.lobe_radius_nm, 0.0, 1e5, low_open=True)
        check_range("lobe_sigma_nm", self.lobe_sigma_nm, 0.0, 1e5, low_open=True)
        check_range("rotation_rad_per_nm", self.rotation_rad_per_nm, 0.0, 10.0, low_open=True)
        check_range("background_counts", self.background_counts, 0.0, MAX_BACKGROUND_COUNTS)


@dataclass(frozen=True)
class ScanConfig:
    """Circular scan of the photon counter.

    Attributes:
        n_points: n_CirclePts, measurement points per scan, at angles 2 pi i / n.
        scan_radius_nm: r_scan, radius of the scan circle, nm.
        rate_hz: scans (and controller updates) per second; T = 1 / rate_hz.
    """

    n_points: int = 15
    scan_radius_nm: float = 1200.0
    rate_hz: float = 2000.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_points", check_int_range("n_points", self.n_points, 3, 1024))
        check_range("scan_radius_nm", self.scan_radius_nm, 0.0, 1e5, low_open=True)
        check_range("rate_hz", self.rate_hz, 0.0, 1e6, low_open=True)

    @property
    def period_s(self) -> float:
        """T, the time between scans, s."""
        return 1.0 / self.rate_hz

    @property
    def dwell_time_s(self) -> float:
        """Dwell time at each scan point, s."""
        return self.period_s / self.n_points


@dataclass(frozen=True)
class MotionConfig:
    """Brownian motion of the particle, eq. (1).

    Attributes:
        diffusion_um2_per_s: D, diffusion coefficient, um^2/s.
    """

    diffusion_um2_per_s: float = 1.0

    def __post_init__(self) -> None:
        check_range("diffusion_um2_per_s", self.diffusion_um2_per_s, 0.0, 1e3)


@dataclass(frozen=True)
class StageConfig:
    """Galvo (x, y) and piezo (z) actuator.

    A bandwidth of 0 Hz means an ideal actuator (the position is the command); a positive
    bandwidth gives a first-order lag with that -3 dB frequency. Commands are clipped to
    +/- the travel half-range.

    Attributes:
        bandwidth_xy_hz: galvo bandwidth, Hz (0 = ideal).
        bandwidth_z_hz: piezo bandwidth, Hz (0 = ideal).
        travel_xy_nm: galvo half-range, nm (positions clipped to [-travel, travel]).
        travel_z_nm: piezo half-range, nm.
    """

    bandwidth_xy_hz: float = 0.0
    bandwidth_z_hz: float = 0.0
    travel_xy_nm: float = 100_000.0
    travel_z_nm: float = 100_000.0

    def __post_init__(self) -> None:
        check_range("bandwidth_xy_hz", self.bandwidth_xy_hz, 0.0, 1e7)
        check_range("bandwidth_z_hz", self.bandwidth_z_hz, 0.0, 1e7)
        check_range("travel_xy_nm", self.travel_xy_nm, 0.0, 1e9, low_open=True)
        check_range("travel_z_nm", self.travel_z_nm, 0.0, 1e9, low_open=True)

    def lag_factors(self, period_s: float) -> tuple[float, float]:
        """Per-step first-order lag gains (xy, z): 1 - exp(-2 pi f T), 1 for ideal."""
        return (_lag(self.bandwidth_xy_hz, period_s), _lag(self.bandwidth_z_hz, period_s))


def _lag(bandwidth_hz: float, period_s: float) -> float:
    if bandwidth_hz == 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * bandwidth_hz * period_s)

"""The reference closed-loop episode runner: instrument, tracker and stage in one process.

One scan k of the loop, for every episode of the batch at once:

1. the instrument measures counts around the stage's actual position x_s[k] with the
   particle at x_p[k] (photon stream of step k);
2. the tracker turns the counts into e_x, e_y, theta_hat and commands x_s[k] + K e (eq. 8);
3. the stage moves towards the command, giving x_s[k+1];
4. the tracking error x_s[k] - x_p[k] is accounted; an episode is lost at the first scan
   whose 3D error exceeds gamma.

The node graph runs exactly these core calls in three processes; the tests check that both
give the same episode for the same seed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_common.core.validation import check_int_range, check_range
from dh_tracker_control.core.ml_tracker import MlSettings, MlTracker, PsfModel
from dh_tracker_control.core.tracker import (
    ControllerConfig,
    compensated_command_nm,
    estimate,
    loop_gains_of,
    next_command_nm,
)
from dh_tracker_sim.core.config import MotionConfig, PsfConfig, ScanConfig, StageConfig
from dh_tracker_sim.core.instrument import measure_scan
from dh_tracker_sim.core.metrics import EpisodeMetrics, MetricsAccumulator
from dh_tracker_sim.core.physics import brownian_trajectory_nm, scan_angles_rad, stage_step_nm

__all__ = ["EpisodeBatch", "EpisodeConfig", "EpisodeTrace", "MlModelScale", "n_scans",
           "run_episodes"]


@dataclass(frozen=True)
class MlModelScale:
    """Calibration errors of the ML filter's model: each factor multiplies the instrument's
    true value to give the value the filter assumes (1 = calibrated exactly).

    Attributes:
        peak: G, the peak counts of a lobe.
        lobe_radius: the lobe distance from the PSF centre.
        sigma: sigma_DH, the lobe width.
        rotation: k_theta, the lobe rotation per nm of z.
        diffusion: D of the motion model (the prior's growth 2DT per scan).
        background: N_B, background counts per scan point.
    """

    peak: float = 1.0
    lobe_radius: float = 1.0
    sigma: float = 1.0
    rotation: float = 1.0
    diffusion: float = 1.0
    background: float = 1.0

    def __post_init__(self) -> None:
        for name in ("peak", "lobe_radius", "sigma", "rotation", "diffusion", "background"):
            check_range(f"ml_model_scale.{name}", getattr(self, name), 0.0, 100.0,
                        low_open=True)

    def as_tuple(self) -> tuple[float, ...]:
        """(peak, lobe_radius, sigma, rotation, diffusion, background)."""
        return (self.peak, self.lobe_radius, self.sigma, self.rotation, self.diffusion,
                self.background)


@dataclass(frozen=True)
class EpisodeConfig:
    """Everything that defines a closed-loop episode except its seed.

    Attributes:
        gamma_nm: loss threshold on |x_s - x_p|, nm.
        duration_s: episode length, s.
        ml_model_scale: the ML filter's model errors (estimator ``ml`` only); default: the
            filter is calibrated to the simulated instrument exactly.
        delay_scans: the loop's delay m: the command answering scan k acts on scan k + 1 + m
            (scan j is measured at the stage position commanded from scan max(0, j - 1 - m);
            the graph's ``loop_delay_scans``); the ML filter predicts m + 1 scans ahead.
        delay_compensation: the paper's estimator with the delay-compensated command
            (core.tracker.compensated_command_nm) with a = |K| J (core.tracker.loop_gains_of)
            instead of eq. (8); the tracker node's ``delay_compensation``.
    """

    psf: PsfConfig = field(default_factory=PsfConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    stage: StageConfig = field(default_factory=StageConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    gamma_nm: float = 500.0
    duration_s: float = 30.0
    ml_model_scale: MlModelScale = field(default_factory=MlModelScale)
    delay_scans: int = 0
    delay_compensation: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay_scans",
                           check_int_range("delay_scans", self.delay_scans, 0, 10_000))
        check_range("gamma_nm", self.gamma_nm, 0.0, 1e6, low_open=True)
        check_range("duration_s", self.duration_s, 0.0, 1e5, low_open=True)


def n_scans(config: EpisodeConfig) -> int:
    """Number of scans in an episode: round(duration * rate)."""
    return max(1, int(round(config.duration_s * config.scan.rate_hz)))


@dataclass(frozen=True)
class EpisodeTrace:
    """Per-scan record of a batch, arrays of shape ``(B, K, ...)``, nm / counts / rad."""

    particle_nm: NDArray[np.float64]   #: x_p[k], (B, K, 3)
    stage_nm: NDArray[np.float64]      #: x_s[k], the scan centre of scan k, (B, K, 3)
    command_nm: NDArray[np.float64]    #: command answering scan k, (B, K, 3)
    counts: NDArray[np.int64]          #: counts of scan k, (B, K, n)
    theta_hat: NDArray[np.float64]     #: (B, K)


@dataclass(frozen=True)
class EpisodeBatch:
    """Result of :func:`run_episodes`."""

    seeds: NDArray[np.uint64]
    metrics: EpisodeMetrics
    trace: EpisodeTrace | None


def episode_trajectories_nm(config: EpisodeConfig, seeds: NDArray[np.uint64],
                            trajectories_nm: ArrayLike | None = None) -> NDArray[np.float64]:
    """The particle trajectories of a batch: the seeds' own Brownian motion, or the recorded
    ``trajectories_nm`` (checked to have shape ``(B, >= K, 3)``).

    Raises:
        ValueError: naming the shape found and the shape expected.
    """
    steps = n_scans(config)
    if trajectories_nm is None:
        return brownian_trajectory_nm(seeds, steps, config.motion.diffusion_um2_per_s,
                                      config.scan.period_s)
    particle = np.asarray(trajectories_nm, dtype=float)
    if particle.ndim != 3 or particle.shape[0] != seeds.size or particle.shape[1] < steps \
            or particle.shape[2] != 3:
        raise ValueError(f"trajectories_nm has shape {particle.shape}; expected "
                         f"({seeds.size}, >= {steps}, 3)")
    return particle


def ml_for_episode(config: EpisodeConfig, batch: int) -> MlTracker:
    """The ML filter of an episode: its model calibrated to the episode's PSF (G, R, sigma,
    k_theta, N_B) and its motion model to the episode's D and scan period, each times its
    ``ml_model_scale`` factor."""
    psf, ctrl, e = config.psf, config.controller, config.ml_model_scale
    model = PsfModel(max(psf.peak_counts, 1e-9) * e.peak, psf.lobe_radius_nm * e.lobe_radius,
                     psf.lobe_sigma_nm * e.sigma, psf.rotation_rad_per_nm * e.rotation,
                     max(psf.background_counts, 1e-9) * e.background)
    settings = MlSettings(config.motion.diffusion_um2_per_s * e.diffusion, config.scan.period_s,
                          ctrl.ml_iterations, ctrl.ml_max_step_nm, ctrl.ml_initial_sigma_nm,
                          ctrl.ml_velocity_gain, config.delay_scans)
    return MlTracker(batch, model, settings)


def run_episodes(
    config: EpisodeConfig,
    seeds: ArrayLike,
    *,
    trajectories_nm: ArrayLike | None = None,
    record: bool = False,
    stop_on_loss: bool = True,
    delay_scans: int | None = None,
    compensation_loop_gains: ArrayLike | None = None,
) -> EpisodeBatch:
    """Run closed-loop episodes, one per seed.

    Args:
        config: the episode configuration, shared by the batch.
        seeds: episode seeds, shape ``(B,)``; seed the photon stream and (unless
            ``trajectories_nm`` is given) the particle's Brownian motion.
        trajectories_nm: recorded particle positions, shape ``(B, K', 3)`` with K' >= the
            episode's scans; replaces the seed's own trajectory (replay of recorded episodes).
        record: keep the per-scan :class:`EpisodeTrace` (memory O(B K n)).
        stop_on_loss: stop once every episode of the batch is lost.
        delay_scans: the loop's delay m (None: ``config.delay_scans``): scan j (j >= 1) is
            measured at the stage position that answered scan max(0, j - 1 - m) (the
            graph's ``loop_delay_scans``); 0: the undelayed loop.
        compensation_loop_gains: the tracker's ``delay_compensation`` with these loop
            gains (x, y, z) (core.tracker.compensated_command_nm); None: eq. (8), or with
            ``config.delay_compensation`` a = |K| J.

    Returns:
        :class:`EpisodeBatch` with the metrics of each episode.
    """
    seeds = np.atleast_1d(np.asarray(seeds)).astype(np.uint64)
    if delay_scans is None:
        delay_scans = config.delay_scans
    elif delay_scans != config.delay_scans:
        config = dataclasses.replace(config, delay_scans=int(delay_scans))  # the ML lead
    if compensation_loop_gains is None and config.delay_compensation:
        compensation_loop_gains = loop_gains_of(config.controller.gains)
    batch = seeds.size
    steps = n_scans(config)
    period = config.scan.period_s
    particle = episode_trajectories_nm(config, seeds, trajectories_nm)
    angles = scan_angles_rad(config.scan.n_points)
    lag_xy, lag_z = config.stage.lag_factors(period)
    ctrl = config.controller
    stage = particle[:, 0].copy() * 0.0   # the stage starts at the origin, on the particle
    ml = ml_for_episode(config, batch) if ctrl.estimator == "ml" else None
    if ml is not None:
        off_x = config.scan.scan_radius_nm * np.cos(angles)
        off_y = config.scan.scan_radius_nm * np.sin(angles)
    acc = MetricsAccumulator(batch, config.gamma_nm)
    if record:
        rec = {
            "particle_nm": particle[:, :steps].copy(),
            "stage_nm": np.full((batch, steps, 3), np.nan),
            "command_nm": np.full((batch, steps, 3), np.nan),
            "counts": np.zeros((batch, steps, config.scan.n_points), dtype=np.int64),
            "theta_hat": np.full((batch, steps), np.nan),
        }
    history = [stage]          # history[i]: the stage position after command i - 1
    last_command = stage
    for k in range(steps):
        x_p = particle[:, k]
        if delay_scans:
            stage = history[0] if k == 0 else history[max(1, k - delay_scans)]
        counts = measure_scan(seeds, k, stage, x_p, config.psf, config.scan)
        est = estimate(counts, angles, ctrl.min_peak_separation_rad)
        if ml is not None:
            command = ml.command_nm(stage, counts, off_x, off_y)
        elif compensation_loop_gains is None:
            command = next_command_nm(stage, est, ctrl)
        else:
            if k == 0:
                last_command = stage
            command = last_command = compensated_command_nm(stage, last_command, est, ctrl,
                                                            compensation_loop_gains)
        alive = acc.add(stage - x_p, est.total)
        if record:
            rec["stage_nm"][:, k] = stage
            rec["command_nm"][:, k] = command
            rec["counts"][:, k] = counts
            rec["theta_hat"][:, k] = est.theta_hat
        if stop_on_loss and not alive.any():
            break
        stage = stage_step_nm(history[-1] if delay_scans else stage, command, lag_xy, lag_z,
                              config.stage.travel_xy_nm, config.stage.travel_z_nm)
        if delay_scans:
            history.append(stage)
    metrics = acc.result(period, config.scan.n_points, config.psf.background_counts)
    trace = EpisodeTrace(**rec) if record else None
    return EpisodeBatch(seeds=seeds, metrics=metrics, trace=trace)



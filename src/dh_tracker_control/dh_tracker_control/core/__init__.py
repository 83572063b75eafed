"""Pure-numpy core of the estimator-controller and its evaluation (no ROS imports)."""

from .episode import EpisodeBatch, EpisodeConfig, EpisodeTrace, n_scans, run_episodes
from .metrics import EpisodeMetrics, MetricsAccumulator, first_passage_time_s
from .tracker import ControllerConfig, Estimate, estimate, next_command_nm

__all__ = [
    "ControllerConfig",
    "EpisodeBatch",
    "EpisodeConfig",
    "EpisodeMetrics",
    "EpisodeTrace",
    "Estimate",
    "MetricsAccumulator",
    "estimate",
    "first_passage_time_s",
    "n_scans",
    "next_command_nm",
    "run_episodes",
]

"""Pure-numpy core of the evaluation and tuning (no ROS imports): the reference closed-loop
runner, the batch evaluator and its compiled kernels, parallel evaluation, PSO, local
refinement and Algorithm 1."""

from .episode import EpisodeBatch, EpisodeConfig, EpisodeTrace, n_scans, run_episodes

__all__ = [
    "EpisodeBatch",
    "EpisodeConfig",
    "EpisodeTrace",
    "n_scans",
    "run_episodes",
]

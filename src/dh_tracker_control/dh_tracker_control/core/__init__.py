"""Pure-numpy core of the estimator-controller (no ROS imports)."""

from .tracker import ControllerConfig, Estimate, SingleScanEstimator, estimate, next_command_nm

__all__ = [
    "ControllerConfig",
    "Estimate",
    "SingleScanEstimator",
    "estimate",
    "next_command_nm",
]

"""Pure-numpy core of the simulated instrument (no ROS imports)."""

from dh_tracker_common.core.validation import ConfigError

from .config import (
    DEFAULT_ROTATION_RAD_PER_NM,
    PAPER_ROTATION_RAD_PER_NM,
    MotionConfig,
    PsfConfig,
    ScanConfig,
    StageConfig,
)

__all__ = [
    "DEFAULT_ROTATION_RAD_PER_NM",
    "PAPER_ROTATION_RAD_PER_NM",
    "ConfigError",
    "MotionConfig",
    "PsfConfig",
    "ScanConfig",
    "StageConfig",
]

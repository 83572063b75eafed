"""Pure-numpy core of the simulated instrument (no ROS imports)."""

from .config import (
    DEFAULT_ROTATION_RAD_PER_NM,
    PAPER_ROTATION_RAD_PER_NM,
    MotionConfig,
    PsfConfig,
    ScanConfig,
    StageConfig,
)
from .validation import ConfigError

__all__ = [
    "DEFAULT_ROTATION_RAD_PER_NM",
    "PAPER_ROTATION_RAD_PER_NM",
    "ConfigError",
    "MotionConfig",
    "PsfConfig",
    "ScanConfig",
    "StageConfig",
]

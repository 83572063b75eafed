"""What the benchmarks share: the source tree on sys.path, the machine's load, a process's
CPU time, and the paper's optimum Theta."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: Theta = [G, R (nm), n_points, r_scan (nm), k3 (nm/rad)], the paper's D = 1 optimum in the
#: project's default (swapped) reading: config_to_theta(EpisodeConfig()).
PAPER_OPTIMUM = np.array([22.565, 1200.0, 15, 971.9, 62.19])


def use_source_tree() -> None:
    """Import the pure-Python cores from src/ (no colcon build needed)."""
    for sub in ("src/dh_tracker_common", "src/dh_tracker_sim", "src/dh_tracker_control",
                "src/dh_tracker_bag", "src/dh_tracker_tuning"):
        if str(ROOT / sub) not in sys.path:
            sys.path.insert(0, str(ROOT / sub))


def load() -> list[float]:
    """The 1, 5 and 15 minute load averages."""
    return [round(v, 2) for v in os.getloadavg()]


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process (all its threads), s; None once it has exited."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

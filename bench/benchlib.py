"""What the benchmarks share: the source tree on sys.path, the machine's load, a process's
CPU time, the paper's optimum Theta, and where results go."""

from __future__ import annotations

import argparse
import os
import sys
import time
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


#: where a run's results go unless ``--out`` names a file: a fresh file outside the
#: committed bench/results/ (git ignores build/)
RUNS_DIR = ROOT / "build" / "bench"


def default_out(name: str) -> Path:
    """``build/bench/<name>_<UTC time>.json``: never one of the committed results."""
    return RUNS_DIR / f"{name}_{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.json"


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows "(default: ...)" except for flags and options without a default."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def parser(doc: str, name: str) -> argparse.ArgumentParser:
    """An argument parser that shows every default in ``--help`` and has ``--out``.

    ``--out`` defaults to :func:`default_out` (a fresh file under build/bench/); the
    committed bench/results/<name>.json is rewritten only when named explicitly."""
    p = argparse.ArgumentParser(description=doc,
                                formatter_class=_Formatter)
    p.add_argument("--out", type=Path, default=None,
                   help=f"results file (default: a new build/bench/{name}_<UTC time>.json; "
                        f"the committed results are bench/results/{name}.json)")
    return p


def out_path(args: argparse.Namespace, name: str) -> Path:
    """The results file of a run: ``--out`` or a fresh default; its folder is created."""
    path = args.out if args.out is not None else default_out(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path

"""The tracker graph, described once: read by the launch file and by the graph command.

``hardware`` nodes are the instrument side of the hardware contract; with
``use_sim_hardware`` false they are left out and real drivers provide their topics.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

__all__ = ["CLOCK_MODES", "GRAPH", "RECORDER", "NodeSpec", "config_dir", "params_files"]

CLOCK_MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: ``ros2 run <package> <executable>`` named ``name``."""

    package: str
    executable: str
    name: str
    hardware: bool = False


GRAPH = (
    NodeSpec("dh_tracker_sim", "instrument", "instrument", hardware=True),
    NodeSpec("dh_tracker_sim", "stage", "stage", hardware=True),
    NodeSpec("dh_tracker_control", "tracker", "tracker"),
    NodeSpec("dh_tracker_control", "supervisor", "supervisor"),
)

#: the optional bag recorder (``graph --record DIR``); not part of the launch file's graph
RECORDER = NodeSpec("dh_tracker_bag", "recorder", "recorder")


def config_dir() -> str:
    """The installed config folder (share/dh_tracker_control/config)."""
    from ament_index_python.packages import get_package_share_directory

    return os.path.join(get_package_share_directory("dh_tracker_control"), "config")


def params_files(clock_mode: str, directory: str | None = None) -> list[str]:
    """The params files of a clock mode, in load order.

    Raises:
        ValueError: for an unknown clock mode.
    """
    if clock_mode not in CLOCK_MODES:
        raise ValueError(f"clock_mode = {clock_mode!r}; expected one of {', '.join(CLOCK_MODES)}")
    directory = directory or config_dir()
    files = [os.path.join(directory, "graph.yaml")]
    if clock_mode == "realtime":
        files.append(os.path.join(directory, "realtime.yaml"))
    return files

"""container: several nodes of the tracker graph in one process, on one executor.

    container instrument stage --ros-args --params-file config/graph.yaml

Each node keeps its own name, parameters (its section of the params files) and topics; the
nodes only share the process, its DDS participant and one executor, so messages between
them skip the inter-process transport (Fast DDS delivers them within the process) and no
wake-up of another process is needed on that hop. Every node still runs on its own with
``ros2 run`` as well; which processes a graph uses is chosen by its layout
(:data:`dh_tracker_bringup.graph_description.LAYOUTS`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from rclpy.node import Node

__all__ = ["CONTAINABLE", "main"]

#: nodes a container can host (the names the params files use)
CONTAINABLE = ("instrument", "stage", "tracker", "supervisor")


def _factory(name: str) -> tuple[Callable[[], Node], Callable[[Node], bool] | None]:
    if name == "instrument":
        from dh_tracker_sim.instrument_node import Instrument, finished

        return Instrument, finished
    if name == "stage":
        from dh_tracker_sim.stage_node import Stage

        return Stage, None
    if name == "tracker":
        from dh_tracker_control.tracker_node import Tracker

        return Tracker, None
    from dh_tracker_sim.supervisor_node import Supervisor

    return Supervisor, None


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_bringup container NODE [NODE ...]``."""
    from rclpy.utilities import remove_ros_args

    from dh_tracker_common.params import checked_params_files, run_nodes

    argv = list(sys.argv if args is None else args)
    checked_params_files(argv)        # one line, before rcl parses (and refuses) them
    try:
        names = remove_ros_args(argv)[1:]
    except Exception as error:  # RCLInvalidROSArgsError: one line, no traceback
        print(f"invalid ROS arguments: {str(error).splitlines()[0]}", file=sys.stderr)
        raise SystemExit(2) from None
    unknown = [n for n in names if n not in CONTAINABLE]
    if not names or unknown or len(set(names)) != len(names):
        print(f"container: nodes {names} are not allowed; expected distinct names among "
              f"{', '.join(CONTAINABLE)}", file=sys.stderr)
        raise SystemExit(2)
    run_nodes([_factory(n) for n in names], argv)


if __name__ == "__main__":
    main()

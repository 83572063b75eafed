"""Run a program as a hardware deployment would: without the simulator and the tuner.

    python deployment_only.py PROGRAM [ARGS...]      # a Python script, e.g. the tracker
    python deployment_only.py -c CODE

Every import of a package outside the deployment set (dh_tracker_sim, dh_tracker_tuning,
dh_tracker_bag, dh_tracker_bringup) raises ImportError, whether or not it is installed,
so a program that runs under this wrapper does not need those packages.
"""

from __future__ import annotations

import importlib.abc
import runpy
import sys

REFUSED = ("dh_tracker_sim", "dh_tracker_tuning", "dh_tracker_bag", "dh_tracker_bringup")


class RefuseOutsideDeployment(importlib.abc.MetaPathFinder):
    """Refuses the packages a deployment does not install."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname.split(".")[0] in REFUSED:
            raise ImportError(f"{fullname} is not part of the hardware deployment "
                              f"(refused by {__file__})")
        return None


def main() -> None:
    sys.meta_path.insert(0, RefuseOutsideDeployment())
    for name in [m for m in sys.modules if m.split(".")[0] in REFUSED]:
        del sys.modules[name]
    if sys.argv[1] == "-c":
        exec(compile(sys.argv[2], "<deployment_only -c>", "exec"), {"__name__": "__main__"})
        return
    program = sys.argv[1]
    sys.argv = sys.argv[1:]
    runpy.run_path(program, run_name="__main__")


if __name__ == "__main__":
    main()

"""Settings for every test: numba's cache outside the source tree, one ROS domain range per
pytest-xdist worker, and the real-time tests marked to run on their own (``make test`` runs
them after the parallel part)."""

from __future__ import annotations

import os
from pathlib import Path

import numba_warmup
import pytest

ROOT = Path(__file__).resolve().parents[1]

# The compiled kernels are compiled once per version of the core sources and machine and
# cached under build/ (git-ignored, writable, removed by `make clean`; test/numba_warmup.py
# fills it), not beside the sources; set before a test module imports numba, and inherited
# by the node processes the tests start.
os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_warmup.cache_dir()))

# One BLAS thread in every node process a test starts, as the graph command and the launch
# file give theirs (graph_description.process_env)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# Under pytest-xdist each worker (gw0, gw1, ...) has DH_TEST_DOMAIN_SPAN domains of its own
# from DH_TEST_DOMAIN_BASE (test/graph/conftest.py: domain_ids); the last of them is the
# worker's ROS_DOMAIN_ID, for what a test starts with the plain environment.
if "PYTEST_XDIST_WORKER" in os.environ:
    _span = int(os.environ.get("DH_TEST_DOMAIN_SPAN", "20"))
    _first = (int(os.environ.get("DH_TEST_DOMAIN_BASE", "60"))
              + _span * int(os.environ["PYTEST_XDIST_WORKER"].removeprefix("gw")))
    os.environ["ROS_DOMAIN_ID"] = str(_first + _span - 1)

#: test files whose every test is a real-time one (marked ``realtime``)
REALTIME_FILES = ("test/graph/test_realtime.py", "test/graph/test_twin.py")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if Path(item.path).relative_to(ROOT).as_posix() in REALTIME_FILES:
            item.add_marker(pytest.mark.realtime)

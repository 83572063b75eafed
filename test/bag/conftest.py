"""Fixtures for the bag tests: a typestore, small bags built in tmp_path, and (for node tests)
the graph harness of test/graph."""

from __future__ import annotations

import importlib.util
import itertools
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BAG_BIN = ROOT / "install/dh_tracker_bag/lib/dh_tracker_bag"
CONTROL_BIN = ROOT / "install/dh_tracker_control/lib/dh_tracker_control"


@pytest.fixture(scope="session")
def store():
    from dh_tracker_bag.core import make_typestore

    return make_typestore()


def point_stamped(store, i: int, frame: str = "stage"):
    """PointStamped number i: stamp i ms, x = i m."""
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=i // 1000, nanosec=(i % 1000) * 1_000_000)
    return T["geometry_msgs/msg/PointStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame),
        point=T["geometry_msgs/msg/Point"](x=float(i), y=-0.5 * i, z=1e-9 * i))


_HARNESS = {}


def _harness():
    if "module" not in _HARNESS:
        spec = importlib.util.spec_from_file_location("graph_harness",
                                                      ROOT / "test/graph/conftest.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        # Domains after the graph tests' own (same DH_TEST_DOMAIN_BASE).
        module._domains = itertools.count(int(os.environ.get("DH_TEST_DOMAIN_BASE", "60")) + 50)
        _HARNESS["module"] = module
    return _HARNESS["module"]


@pytest.fixture
def graph_harness(tmp_path):
    """The Graph harness of test/graph/conftest.py (real processes, own DDS domain)."""
    pytest.importorskip("rclpy", reason="node tests need rclpy (run via make test)")
    module = _harness()
    module.EXECUTABLES.update({
        "recorder": BAG_BIN / "recorder",
        "player": BAG_BIN / "player",
    })
    missing = [str(p) for p in module.EXECUTABLES.values() if not p.exists()]
    if missing:
        pytest.fail(f"workspace not built (missing {missing}); run `make build`")
    g = module.Graph(tmp_path)
    yield g
    g.close()

"""Fixtures for the bag tests: a typestore, small bags built in tmp_path, and (for node tests)
the graph harness of test/graph."""

from __future__ import annotations

import importlib.util

import pytest
from bag_helpers import BAG_BIN, ROOT


@pytest.fixture(scope="session")
def store():
    """rosbags' Jazzy typestore with the project's messages."""
    from dh_tracker_bag.core import make_typestore

    return make_typestore()


_HARNESS = {}


def _harness():
    if "module" not in _HARNESS:
        spec = importlib.util.spec_from_file_location("graph_harness",
                                                      ROOT / "test/graph/conftest.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        # Domains apart from the graph tests' own (the other half of this process's span).
        module._domains = module.domain_ids(half=1)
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

"""The package layout keeps its arrows one way (docs/ARCHITECTURE.md).

Reads every package.xml and every import under src/ (no ROS needed) and fails on a
dependency that points the wrong way, on an import of a workspace package that the
importing package does not declare, and on a ROS import in a pure core module.
"""

from __future__ import annotations

import ast
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"

#: The one allowed direction of every arrow: package -> workspace packages it may use.
#: The deployment set (msgs, common, control) never reaches the simulator or the tuner.
ALLOWED = {
    "dh_tracker_msgs": set(),
    "dh_tracker_common": {"dh_tracker_msgs"},
    "dh_tracker_control": {"dh_tracker_msgs", "dh_tracker_common"},
    "dh_tracker_sim": {"dh_tracker_msgs", "dh_tracker_common"},
    "dh_tracker_bag": {"dh_tracker_msgs", "dh_tracker_common"},
    "dh_tracker_tuning": {"dh_tracker_msgs", "dh_tracker_common", "dh_tracker_control",
                          "dh_tracker_sim", "dh_tracker_bag"},
    "dh_tracker_bringup": {"dh_tracker_msgs", "dh_tracker_common", "dh_tracker_control",
                           "dh_tracker_sim", "dh_tracker_bag"},
}
#: What a lab deploying the tracker with real drivers builds and installs.
DEPLOYMENT = {"dh_tracker_msgs", "dh_tracker_common", "dh_tracker_control"}
#: Modules a pure core must not import (it runs and is tested without ROS).
ROS_MODULES = ("rclpy", "rcl_interfaces", "builtin_interfaces", "geometry_msgs", "std_msgs",
               "std_srvs", "rosgraph_msgs", "dh_tracker_msgs", "launch", "launch_ros",
               "ament_index_python")


def packages() -> list[str]:
    return sorted(p.parent.name for p in SRC.glob("*/package.xml"))


def declared(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    assert root.findtext("name") == package
    tags = ("depend", "exec_depend", "build_depend", "build_export_depend")
    return {e.text.strip() for tag in tags for e in root.iter(tag) if e.text}


def imported_full(path: Path) -> set[str]:
    """Dotted names of every module ``path`` imports (absolute imports only)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def imported_modules(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports (absolute imports only)."""
    return {name.split(".")[0] for name in imported_full(path)}


def python_files(package: str) -> list[Path]:
    return sorted(p for p in (SRC / package).rglob("*.py") if "build" not in p.parts)


def test_every_package_is_known():
    assert packages() == sorted(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_declared_dependencies_point_one_way(package):
    workspace = {d for d in declared(package) if d.startswith("dh_tracker_")}
    wrong = workspace - ALLOWED[package]
    assert not wrong, f"{package}/package.xml depends on {sorted(wrong)}: against the arrows"


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_are_declared_and_point_one_way(package):
    deps = declared(package)
    for path in python_files(package):
        used = {m for m in imported_modules(path) if m.startswith("dh_tracker_")} - {package}
        undeclared = used - deps
        assert not undeclared, f"{path.relative_to(SRC)} imports {sorted(undeclared)}, " \
                               f"which {package}/package.xml does not declare"
        wrong = used - ALLOWED[package]
        assert not wrong, f"{path.relative_to(SRC)} imports {sorted(wrong)}: against the arrows"


#: Packages with a pure core (bringup and msgs have none).
WITH_CORE = sorted(set(ALLOWED) - {"dh_tracker_msgs", "dh_tracker_bringup"})


@pytest.mark.parametrize("package", WITH_CORE)
def test_core_modules_import_no_ros(package):
    cores = sorted((SRC / package).glob(f"{package}/core/**/*.py"))
    assert cores, f"{package} has no core/"
    for path in cores:
        ros = sorted(m for m in imported_modules(path) if m in ROS_MODULES)
        assert not ros, f"{path.relative_to(SRC)} imports {ros}: a core has no ROS import"
        outside = sorted(m for m in imported_full(path) if m.startswith("dh_tracker_")
                         and m.split(".")[:2] != [m.split(".")[0], "core"])
        assert not outside, f"{path.relative_to(SRC)} imports {outside}: a core uses only " \
                            "other packages' cores"


def test_the_deployment_set_is_closed():
    """Everything the tracker needs is in the deployment set: nothing that simulates."""
    for package in DEPLOYMENT:
        inside = {d for d in declared(package) if d.startswith("dh_tracker_")}
        assert inside <= DEPLOYMENT, f"{package} pulls {sorted(inside - DEPLOYMENT)} in"


def test_the_checker_sees_a_wrong_arrow(tmp_path):
    """The import scan finds an import that would point the wrong way."""
    bad = tmp_path / "bad.py"
    bad.write_text("from dh_tracker_sim.core import physics\nimport numpy\n"
                   "def f():\n    import dh_tracker_tuning.core\n")
    assert imported_modules(bad) == {"dh_tracker_sim", "numpy", "dh_tracker_tuning"}
    assert {"dh_tracker_sim", "dh_tracker_tuning"} - ALLOWED["dh_tracker_control"]

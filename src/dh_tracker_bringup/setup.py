"""ament_python package dh_tracker_bringup."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "dh_tracker_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        # The workspace-level config/ is the one source of the params files.
        (f"share/{PACKAGE}/config", glob("../../config/*.yaml") + glob("../../config/*.json")),
        (f"share/{PACKAGE}/config/tuned", glob("../../config/tuned/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description=("Graph description, graph command, component container and launch file of the dh- "
                 "tracker graph."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"graph = {PACKAGE}.graph:main",
            f"container = {PACKAGE}.container:main",
        ],
    },
)

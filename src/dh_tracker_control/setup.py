"""ament_python package dh_tracker_control."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "dh_tracker_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        # The workspace-level config/ is the one source of the params files.
        (f"share/{PACKAGE}/config", glob("../../config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description="DH-PSF estimator-controller, supervisor, graph launcher and evaluation.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"tracker = {PACKAGE}.tracker_node:main",
            f"supervisor = {PACKAGE}.supervisor_node:main",
            f"graph = {PACKAGE}.graph:main",
            f"container = {PACKAGE}.container:main",
            f"run_episode = {PACKAGE}.run_episode:main",
            f"episode_library = {PACKAGE}.episode_library:main",
            f"tune = {PACKAGE}.tune:main",
            f"tuner = {PACKAGE}.tuner_node:main",
            f"evaluate = {PACKAGE}.evaluation.cli:main",
        ],
    },
)

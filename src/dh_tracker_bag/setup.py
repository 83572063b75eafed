"""ament_python package dh_tracker_bag."""

from setuptools import find_packages, setup

PACKAGE = "dh_tracker_bag"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # The workspace-level config/ is the one source of the params files.
        (f"share/{PACKAGE}/config", ["../../config/recorder.yaml", "../../config/player.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description="Record, replay, inspect and recover rosbag2 MCAP bags without rosbag2.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"recorder = {PACKAGE}.recorder_node:main",
            f"player = {PACKAGE}.player_node:main",
            f"record = {PACKAGE}.cli:record",
            f"play = {PACKAGE}.cli:play",
            f"info = {PACKAGE}.cli:info",
            f"recover = {PACKAGE}.cli:recover",
            f"plot = {PACKAGE}.cli:plot",
            f"foxglove = {PACKAGE}.foxglove_node:main",
        ],
    },
)

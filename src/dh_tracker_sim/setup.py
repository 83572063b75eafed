"""ament_python package dh_tracker_sim."""

from setuptools import find_packages, setup

PACKAGE = "dh_tracker_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description=("Simulated DH-PSF instrument, stage and episode supervisor (ROS 2 nodes, numpy "
                 "core)."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"instrument = {PACKAGE}.instrument_node:main",
            f"stage = {PACKAGE}.stage_node:main",
            f"supervisor = {PACKAGE}.supervisor_node:main",
            f"sim_viewer = {PACKAGE}.viewer_node:main",
        ],
    },
)

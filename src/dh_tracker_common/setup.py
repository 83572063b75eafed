"""ament_python package dh_tracker_common."""

from setuptools import find_packages, setup

PACKAGE = "dh_tracker_common"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["fastdds_loopback.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description=("Hardware contract (topics, QoS, units on the wire) and node helpers shared by "
                 "every dh-tracker node."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
        ],
    },
)

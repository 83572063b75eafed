"""ament_python package dh_tracker_control."""


from setuptools import find_packages, setup

PACKAGE = "dh_tracker_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # The workspace-level config/ is the one source of the params files.
        (f"share/{PACKAGE}/config", ["../../config/graph.yaml", "../../config/realtime.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description="DH-PSF estimator-controller (numpy core) and the tracker node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"tracker = {PACKAGE}.tracker_node:main",
            f"tracker_viewer = {PACKAGE}.viewer_node:main",
        ],
    },
)

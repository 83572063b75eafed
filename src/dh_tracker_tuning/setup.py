"""ament_python package dh_tracker_tuning."""


from setuptools import find_packages, setup

PACKAGE = "dh_tracker_tuning"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # The workspace-level config/ is the one source of the params files.
        (f"share/{PACKAGE}/config", ["../../config/tuner.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dh-tracker developers",
    maintainer_email="dev@dh-tracker.invalid",
    description="Closed-loop evaluation and PSO tuning of the DH-PSF tracker on recorded episodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"run_episode = {PACKAGE}.run_episode:main",
            f"episode_library = {PACKAGE}.episode_library:main",
            f"tune = {PACKAGE}.tune:main",
            f"tuner = {PACKAGE}.tuner_node:main",
            f"evaluate = {PACKAGE}.evaluation.cli:main",
            f"evaluate_mismatch = {PACKAGE}.evaluation.mismatch:main",
        ],
    },
)

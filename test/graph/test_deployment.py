"""The tracker stands on its own: it imports and runs with the simulator packages absent.

A hardware deployment installs dh_tracker_msgs, dh_tracker_common and dh_tracker_control
(`colcon build --packages-up-to dh_tracker_control`). Here the tracker runs from the same
install tree with every other workspace package taken off its paths and refused at import
(deployment_only.py), against a scripted instrument that speaks the hardware contract.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import EXECUTABLES, GRAPH_YAML, scan_msg
from geometry_msgs.msg import PointStamped

from dh_tracker_common import topics
from dh_tracker_common.conversions import point_to_nm
from dh_tracker_control.core import ControllerConfig, estimate, next_command_nm
from dh_tracker_msgs.msg import PhotonScan

WRAPPER = Path(__file__).with_name("deployment_only.py")
OUTSIDE = ("dh_tracker_sim", "dh_tracker_tuning", "dh_tracker_bag", "dh_tracker_bringup")


def deployment_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` with the install trees of the non-deployment packages off every path."""
    out = dict(env)
    for var in ("PYTHONPATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "LD_LIBRARY_PATH",
                "PATH"):
        parts = out.get(var, "").split(os.pathsep)
        out[var] = os.pathsep.join(p for p in parts if not any(f"/{pkg}" in p
                                                               for pkg in OUTSIDE))
    return out


def test_the_wrapper_refuses_the_simulator(graph):
    """The check can fail: importing the simulator under the wrapper is an error."""
    env = deployment_env(graph.env)
    done = subprocess.run([sys.executable, str(WRAPPER), "-c", "import dh_tracker_sim.core"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "dh_tracker_sim" in done.stderr
    ok = subprocess.run([sys.executable, str(WRAPPER), "-c",
                         "import dh_tracker_control.tracker_node, dh_tracker_common.params"],
                        env=env, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr


def test_tracker_runs_without_the_simulator(graph):
    env = deployment_env(graph.env)
    assert not any(pkg in env["PYTHONPATH"] for pkg in OUTSIDE)
    log_path = graph.tmp / "tracker.log"           # where graph.wait_for reads its log
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [sys.executable, str(WRAPPER), str(EXECUTABLES["tracker"]), "--ros-args",
             "-r", "__node:=tracker", "--params-file", str(GRAPH_YAML)],
            env=env, stdout=log, stderr=subprocess.STDOUT)
    graph.procs["tracker"] = proc
    graph.listen(PointStamped, topics.STAGE_COMMAND, topics.LOOP_QOS)
    pub = graph.node.create_publisher(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.wait_for(lambda: graph.answering(pub, topics.STAGE_COMMAND) or proc.poll() is not None,
                   30, "the tracker to subscribe and its commands to match")
    assert proc.poll() is None, log_path.read_text()
    rng = np.random.default_rng(11)
    scans = [scan_msg(i, rng.poisson(4.0, 15).tolist(), centre_m=(2e-7 * i, 1e-7, -1e-7))
             for i in range(8)]
    for msg in scans:
        pub.publish(msg)
    graph.wait_for(lambda: len(graph.received(topics.STAGE_COMMAND)) >= len(scans), 15,
                   "a command for every scan")
    commands = graph.received(topics.STAGE_COMMAND)
    assert [c.header.stamp.sec for c in commands] == [m.scan_index for m in scans]
    config = ControllerConfig()
    for msg, cmd in zip(scans, commands, strict=True):
        expected = next_command_nm(point_to_nm(msg.centre),
                                   estimate(np.array(msg.counts), np.array(msg.angles)), config)
        np.testing.assert_allclose(point_to_nm(cmd.point), expected, rtol=1e-12, atol=1e-6)
    assert proc.poll() is None
    assert "not part of the hardware deployment" not in log_path.read_text()

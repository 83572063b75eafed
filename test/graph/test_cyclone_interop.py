"""Another DDS vendor on the same machine sees the graph while it stays off the network:
a Cyclone DDS participant on loopback only (PyPI's cyclonedds; lo, no multicast, no routed
addresses, unicast discovery to 127.0.0.1) discovers the graph's Fast DDS participants
(loopback profile, dh_tracker_common/fastdds_loopback.xml) and their publications, and
decodes photon_scan samples (CDR) that equal the ones rclpy received.

Without the profile, Fast DDS advertises the host's own address (test_loopback.py), which
such a participant cannot use (not an address of lo): it then sees nothing, as Cyclone DDS
0.10 (ROS 2 Jazzy's) on lo does."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dh_tracker_common import topics
from dh_tracker_msgs.msg import PhotonScan

pytest.importorskip("cyclonedds", reason="needs PyPI's cyclonedds (requirements-ros.txt)")

PROBE = Path(__file__).with_name("cyclone_probe.py")


def test_a_cyclone_participant_on_loopback_sees_the_graph(graph):
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    for name in ("stage", "tracker", "supervisor"):
        graph.start(name)
    graph.start("instrument", episode_duration_s=1000.0, min_scan_subscribers=3)
    graph.wait_for(lambda: len(graph.received(topics.PHOTON_SCAN)) > 10, 60, "scans")
    # the probe runs until it has 200 scans and has discovered these publications (each
    # participant's announcements reach it at their own time; a busy machine delays some)
    wanted = "rt/photon_scan,rt/stage/state,rt/stage/command"
    probe = subprocess.run([sys.executable, str(PROBE), str(graph.domain), "60", "200", wanted],
                           env=graph.env, capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr[-3000:]
    seen = json.loads(probe.stdout.splitlines()[-1])
    # the four node processes and this test's participant, each a ROS 2 participant
    ros = [u for u in seen["participants"].values() if u.startswith("enclave=")]
    assert len(ros) >= 5, seen["participants"]
    published = {topic: type_ for topic, type_ in seen["publications"]}
    assert published["rt/photon_scan"] == "dh_tracker_msgs::msg::dds_::PhotonScan_"
    assert published["rt/stage/state"] == "geometry_msgs::msg::dds_::PointStamped_"
    assert published["rt/stage/command"] == "geometry_msgs::msg::dds_::PointStamped_"
    samples = seen["samples"]
    assert len(samples) >= 200
    # the harness's reader is reliable but may run behind the instrument on a loaded
    # machine: wait until it has taken the last scan the probe decoded
    last = max(s["scan_index"] for s in samples)
    graph.wait_for(lambda: graph.received(topics.PHOTON_SCAN)[-1].scan_index >= last, 60,
                   f"the harness's reader to reach scan {last}")
    ours = {m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}
    compared = [s for s in samples if s["scan_index"] in ours]
    assert len(compared) >= 100, (f"the probe decoded scans {samples[0]['scan_index']}.."
                                  f"{last}, the harness has {len(ours)} from {min(ours)} "
                                  f"to {max(ours)}")
    for s in compared:
        m = ours[s["scan_index"]]
        assert s["counts"] == list(m.counts) and s["angles"] == len(m.angles)
        assert s["radius"] == m.radius and s["frame_id"] == m.header.frame_id

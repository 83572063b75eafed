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
import select
import subprocess
import sys
from pathlib import Path

import pytest

from dh_tracker_common import topics
from dh_tracker_msgs.msg import PhotonScan

pytest.importorskip("cyclonedds", reason="needs PyPI's cyclonedds (requirements.txt)")

PROBE = Path(__file__).with_name("cyclone_probe.py")


def test_a_cyclone_participant_on_loopback_sees_the_graph(graph):
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    for name in ("stage", "tracker", "supervisor"):
        graph.start(name)
    # the probe first, until it has discovered the stage's publication (its reader is then
    # known to the graph); then a 4 s episode (8,000 scans, within the harness reader's
    # depth, so the harness takes every scan however far behind it runs). The probe runs
    # until it has 200 scans and has discovered these publications (each participant's
    # announcements reach it at their own time; a busy machine delays some)
    wanted = "rt/photon_scan,rt/stage/state,rt/stage/command"
    probe = subprocess.Popen([sys.executable, str(PROBE), str(graph.domain), "90", "200",
                              wanted, "rt/stage/state"], env=graph.env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert select.select([probe.stdout], [], [], 60)[0], "the probe discovered no stage"
        assert probe.stdout.readline().strip() == "ready", probe.stderr.read()[-3000:]
        graph.start("instrument", episode_duration_s=4.0, min_scan_subscribers=4)
        out, err = probe.communicate(timeout=120)
    finally:
        probe.kill()
    assert probe.returncode == 0, err[-3000:]
    seen = json.loads(out.splitlines()[-1])
    # the four node processes and this test's participant, each a ROS 2 participant
    ros = [u for u in seen["participants"].values() if u.startswith("enclave=")]
    assert len(ros) >= 5, seen["participants"]
    published = {topic: type_ for topic, type_ in seen["publications"]}
    assert published["rt/photon_scan"] == "dh_tracker_msgs::msg::dds_::PhotonScan_"
    assert published["rt/stage/state"] == "geometry_msgs::msg::dds_::PointStamped_"
    assert published["rt/stage/command"] == "geometry_msgs::msg::dds_::PointStamped_"
    samples = seen["samples"]
    assert len(samples) >= 200
    # the harness's reader is reliable and deep enough for the episode: once it holds the
    # probe's last scan it holds every scan the probe decoded
    last = max(s["scan_index"] for s in samples)
    graph.wait_for(lambda: last in {m.scan_index for m in graph.received(topics.PHOTON_SCAN)},
                   60, f"the harness's reader to take scan {last}")
    ours = {m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}
    compared = [s for s in samples if s["scan_index"] in ours]
    assert len(compared) == len(samples), (
        f"the probe decoded {len(samples)} scans from {samples[0]['scan_index']} to {last}, "
        f"the harness has {len(ours)} from {min(ours)} to {max(ours)}")
    for s in compared:
        m = ours[s["scan_index"]]
        assert s["counts"] == list(m.counts) and s["angles"] == len(m.angles)
        assert s["radius"] == m.radius and s["frame_id"] == m.header.frame_id

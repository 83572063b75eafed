"""The packed CDR is the message rclpy would put on the wire: a normal subscriber, a bag
and ``ros2 topic echo`` (rclpy's deserialiser) read exactly the message the normal path
publishes, and the unpacker reads rclpy's own bytes."""

from __future__ import annotations

import math
from array import array

import pytest

pytest.importorskip("rclpy", reason="needs rclpy (run via make test)")

from geometry_msgs.msg import PointStamped
from rclpy.serialization import deserialize_message, serialize_message

from dh_tracker_common.core.cdr import (
    PhotonScanPacker,
    PointStampedPacker,
    unpack_photon_scan,
    unpack_point_stamped,
)
from dh_tracker_msgs.msg import PhotonScan

FRAMES = ["", "s", "st", "stage", "abcdefg", "abcdefgh", "ümlaut", "x" * 13]


def _scan(frame: str, n: int, k: int) -> tuple[PhotonScan, list[float], list[int]]:
    angles = [2 * math.pi * i / max(n, 1) for i in range(n)]
    counts = [(i * 7919 + k) % 2**32 for i in range(n)]
    msg = PhotonScan()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000 + k, 500_000 * k
    msg.scan_index, msg.episode_index = k, 2
    msg.centre.x, msg.centre.y, msg.centre.z = 1e-7 * k, -2.5e-7, 3e-9
    msg.radius, msg.dwell_time = 1.2e-6, 1 / 2000 / max(n, 1)
    msg.angles, msg.counts = array("d", angles), array("I", counts)
    return msg, angles, counts


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("n", [0, 1, 2, 3, 15, 70])
def test_packed_photon_scan_is_the_normal_message(frame, n):
    msg0, angles, _ = _scan(frame, n, 0)
    packer = PhotonScanPacker(frame, angles, msg0.radius, msg0.dwell_time)
    for k in (0, 1, 3):
        msg, _, counts = _scan(frame, n, k)
        data = packer.pack(msg.header.stamp.sec, msg.header.stamp.nanosec, k, 2,
                           (msg.centre.x, msg.centre.y, msg.centre.z), counts)
        assert deserialize_message(data, PhotonScan) == msg
        v = unpack_photon_scan(serialize_message(msg))
        assert (v.sec, v.nanosec, v.frame_id, v.scan_index, v.episode_index) == (
            msg.header.stamp.sec, msg.header.stamp.nanosec, frame, k, 2)
        assert v.centre_m == (msg.centre.x, msg.centre.y, msg.centre.z)
        assert v.angles == tuple(msg.angles) and v.counts == tuple(msg.counts)
        assert (v.radius_m, v.dwell_time_s) == (msg.radius, msg.dwell_time)


@pytest.mark.parametrize("frame", FRAMES)
def test_packed_point_stamped_is_the_normal_message(frame):
    msg = PointStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = -4, 999_999_999
    msg.point.x, msg.point.y, msg.point.z = 1.25e-6, -3e-9, 4e-7
    data = PointStampedPacker(frame).pack(-4, 999_999_999, 1.25e-6, -3e-9, 4e-7)
    assert deserialize_message(data, PointStamped) == msg
    assert unpack_point_stamped(serialize_message(msg)) == (
        -4, 999_999_999, frame, 1.25e-6, -3e-9, 4e-7)

"""The loop's CDR packer/unpacker without ROS (dh_tracker_common.core.cdr)."""

from __future__ import annotations

import math

import pytest

from dh_tracker_common.core.cdr import (
    CdrError,
    PhotonScanPacker,
    PointStampedPacker,
    unpack_photon_scan,
    unpack_point_stamped,
)
from dh_tracker_common.unpack import unpack_or_log

FRAMES = ["", "s", "st", "stage", "abcdefg", "abcdefgh", "ümlaut", "x" * 13]


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("n", [0, 1, 2, 3, 15, 70])
def test_photon_scan_unpacks_what_it_packed(frame, n):
    angles = [2 * math.pi * i / max(n, 1) for i in range(n)]
    counts = [(i * 7919) % 2**32 for i in range(n)]
    packer = PhotonScanPacker(frame, angles, 1.2e-6, 3.3e-5)
    for k in (0, 1, 2**40):           # the buffer is reused: each scan's fields replace the last's
        data = packer.pack(7, 999_999_999, k, 5, (1e-7, -2e-7, 3e-9 * k), counts)
        v = unpack_photon_scan(data)
        assert (v.sec, v.nanosec, v.frame_id, v.scan_index, v.episode_index) == \
            (7, 999_999_999, frame, k, 5)
        assert v.centre_m == (1e-7, -2e-7, 3e-9 * k)
        assert (v.radius_m, v.dwell_time_s) == (1.2e-6, 3.3e-5)
        assert v.angles == tuple(angles) and v.counts == tuple(counts)
        assert len(data) == packer.layout.size and len(data) % 8 == 4


@pytest.mark.parametrize("frame", FRAMES)
def test_point_stamped_unpacks_what_it_packed(frame):
    packer = PointStampedPacker(frame)
    data = packer.pack(-3, 12, 1.5, -2.25, math.inf)
    assert unpack_point_stamped(data) == (-3, 12, frame, 1.5, -2.25, math.inf)


def test_wrong_count_of_counts_is_one_clear_error():
    packer = PhotonScanPacker("stage", [0.0, 1.0, 2.0], 1e-6, 1e-5)
    with pytest.raises(CdrError, match="2 counts for a scan of 3 points"):
        packer.pack(0, 0, 0, 0, (0.0, 0.0, 0.0), [1, 2])
    with pytest.raises(CdrError, match="3 counts for a scan of 3 points"):
        packer.pack(0, 0, 0, 0, (0.0, 0.0, 0.0), [1, 2, -1])


@pytest.mark.parametrize("data", [b"", b"\x01\x00\x00\x00" + bytes(40), bytes(12),
                                  b"\x00\x01\x00\x00" + bytes(8) + b"\xff\x00\x00\x00"
                                  + bytes(40)])
def test_malformed_bytes_raise_cdr_error(data):
    with pytest.raises(CdrError):
        unpack_photon_scan(data)
    with pytest.raises(CdrError):
        unpack_point_stamped(data)


def test_truncated_scan_raises_cdr_error():
    data = PhotonScanPacker("stage", [0.0] * 15, 1e-6, 1e-5).pack(
        0, 0, 0, 0, (0.0, 0.0, 0.0), [1] * 15)
    with pytest.raises(CdrError, match="too short"):
        unpack_photon_scan(data[:-12])


def test_frame_with_nul_is_refused():
    with pytest.raises(CdrError, match="NUL"):
        PointStampedPacker("a\x00b")


class _Logger:
    def __init__(self):
        self.lines = []

    def error(self, text, throttle_duration_sec):
        self.lines.append((text, throttle_duration_sec))


def test_a_node_drops_malformed_bytes_with_one_throttled_line():
    logger = _Logger()
    assert unpack_or_log(unpack_point_stamped, bytes(12), logger, "stage command") is None
    [(text, throttle_s)] = logger.lines
    assert text.startswith("dropping a malformed stage command: ") and throttle_s == 1.0
    good = PointStampedPacker("stage").pack(1, 2, 0.5, 0.0, -0.5)
    assert unpack_or_log(unpack_point_stamped, good, logger, "stage command") == \
        (1, 2, "stage", 0.5, 0.0, -0.5)
    assert len(logger.lines) == 1

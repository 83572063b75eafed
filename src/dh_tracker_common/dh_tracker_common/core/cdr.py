"""The loop's messages as CDR bytes, packed and unpacked without ROS: PhotonScan and
geometry_msgs/PointStamped.

ROS 2 (rmw_fastrtps, rosbag2) puts a message on the wire as a 4-byte encapsulation header
(``00 01 00 00``: plain CDR, little endian) and the fields in declaration order, each
aligned to its own size counted from the end of that header; a string is a uint32 length
(bytes + 1) followed by its bytes and a NUL; a sequence a uint32 count followed by its
elements. So the two messages of the loop are::

    PhotonScan      header{stamp{int32 sec, uint32 nanosec}, string frame_id}
                    uint64 scan_index, uint64 episode_index, float64[3] centre,
                    float64 radius, float64[] angles, uint32[] counts, float64 dwell_time
    PointStamped    header{...}, float64[3] point

A node of the loop packs its message once per scan into a buffer allocated when the frame
and the number of points are known (:class:`PhotonScanPacker`, :class:`PointStampedPacker`)
and publishes the bytes (``Publisher.publish(bytes)``); a raw subscription
(``create_subscription(..., raw=True)``) hands the same bytes to :func:`unpack_photon_scan`
/ :func:`unpack_point_stamped`. That skips rclpy's Python <-> C message conversion on both
sides. A normal subscriber, ``ros2 topic echo`` and a bag see the same message: the bytes
are those rclpy would produce (test/core/test_cdr.py compares them with
``rclpy.serialization``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

__all__ = ["CdrError", "PhotonScanHead", "PhotonScanPacker", "PhotonScanView",
           "PointStampedPacker", "PointStampedView", "unpack_photon_scan",
           "unpack_photon_scan_head", "unpack_point_stamped"]

#: encapsulation header: CDR, little endian (options 0)
ENCAPSULATION = b"\x00\x01\x00\x00"
_HEAD = 4          # alignment counts from the end of the encapsulation header


class CdrError(ValueError):
    """Bytes that are not the CDR of the expected message."""


def _align(offset: int, size: int) -> int:
    """``offset`` (counted from the start of the buffer) rounded up to ``size``, counting
    alignment from the end of the encapsulation header."""
    rel = offset - _HEAD
    return _HEAD + (rel + size - 1) // size * size


def _header_bytes(frame_id: str) -> tuple[bytes, int]:
    """The frame_id's CDR string and the offset just after it (stamp at 4..12)."""
    raw = frame_id.encode()
    if b"\x00" in raw:
        raise CdrError(f"frame_id {frame_id!r} contains a NUL character")
    return struct.pack("<I", len(raw) + 1) + raw + b"\x00", _HEAD + 8 + 4 + len(raw) + 1


_STAMP = struct.Struct("<iI")


class PhotonScanLayout(NamedTuple):
    """Byte offsets of a PhotonScan's fields for one frame_id length and point count."""

    ints: int      # scan_index, episode_index, then centre x, y, z, radius (8-aligned)
    angles: int    # uint32 count, then the float64s
    counts: int    # uint32 count, then the uint32s
    dwell: int     # float64 dwell_time
    size: int


def photon_scan_layout(frame_len: int, n_angles: int, n_counts: int) -> PhotonScanLayout:
    """Offsets of each part for a frame_id of ``frame_len`` bytes."""
    after_frame = _HEAD + 8 + 4 + frame_len + 1
    ints = _align(after_frame, 8)
    angles = ints + 16 + 32                      # 2 uint64 + 4 float64
    pos = angles + 4
    if n_angles:
        pos = _align(pos, 8) + 8 * n_angles
    counts = _align(pos, 4)
    pos = counts + 4 + 4 * n_counts
    dwell = _align(pos, 8)
    return PhotonScanLayout(ints, angles, counts, dwell, dwell + 8)


class PhotonScanPacker:
    """A PhotonScan's CDR in a buffer allocated once for a frame_id and point count; only
    the fields that change per scan are written per scan (:meth:`pack`)."""

    def __init__(self, frame_id: str, angles_rad: Sequence[float], radius_m: float,
                 dwell_time_s: float) -> None:
        frame, _ = _header_bytes(frame_id)
        n = len(angles_rad)
        self.n_points = n
        self.layout = lay = photon_scan_layout(len(frame) - 5, n, n)
        self._buf = buf = bytearray(lay.size)
        buf[0:4] = ENCAPSULATION
        buf[12:12 + len(frame)] = frame
        struct.pack_into("<I", buf, lay.angles, n)
        if n:
            struct.pack_into(f"<{n}d", buf, _align(lay.angles + 4, 8), *angles_rad)
        struct.pack_into("<I", buf, lay.counts, n)
        struct.pack_into("<d", buf, lay.dwell, dwell_time_s)
        self._fixed = struct.Struct("<QQdddd")
        self._radius = float(radius_m)
        self._counts = struct.Struct(f"<{n}I")

    def pack(self, sec: int, nanosec: int, scan_index: int, episode_index: int,
             centre_m: Sequence[float], counts: Sequence[int]) -> bytes:
        """The message's bytes with this scan's stamp, indices, centre (m) and counts."""
        buf, lay = self._buf, self.layout
        _STAMP.pack_into(buf, 4, sec, nanosec)
        x, y, z = centre_m
        self._fixed.pack_into(buf, lay.ints, scan_index, episode_index, x, y, z, self._radius)
        try:
            self._counts.pack_into(buf, lay.counts + 4, *counts)
        except struct.error as error:
            raise CdrError(f"{len(counts)} counts for a scan of {self.n_points} points "
                           f"(each 0..2^32-1): {error}") from None
        return bytes(buf)


class PhotonScanView(NamedTuple):
    """The fields of a PhotonScan taken from its CDR (angles and counts as tuples)."""

    sec: int
    nanosec: int
    frame_id: str
    scan_index: int
    episode_index: int
    centre_m: tuple[float, float, float]
    radius_m: float
    angles: tuple[float, ...]
    counts: tuple[int, ...]
    dwell_time_s: float


_U32 = struct.Struct("<I")
_FIXED = struct.Struct("<QQdddd")
_F64 = struct.Struct("<d")


def _frame(data: bytes, what: str) -> tuple[str, int]:
    if len(data) < 16 or data[1] != 1 or data[0] != 0:
        raise CdrError(f"{what}: {len(data)} bytes starting {bytes(data[:4]).hex()} is not a "
                       "CDR message in little-endian encoding (expected at least 16 bytes "
                       "starting 00010000)")
    (length,) = _U32.unpack_from(data, 12)
    end = 16 + length
    if length < 1 or end > len(data) or data[end - 1] != 0:
        raise CdrError(f"{what}: frame_id length {length} does not fit {len(data)} bytes")
    return bytes(data[16:end - 1]).decode(errors="replace"), end


class PhotonScanHead(NamedTuple):
    """The fields of a PhotonScan before its arrays, taken from its CDR."""

    sec: int
    nanosec: int
    frame_id: str
    scan_index: int
    episode_index: int
    centre_m: tuple[float, float, float]
    radius_m: float


def _photon_scan_head(data: bytes) -> tuple[PhotonScanHead, int]:
    """The head of a PhotonScan's CDR and the offset of its first array."""
    frame_id, pos = _frame(data, "PhotonScan")
    try:
        sec, nanosec = _STAMP.unpack_from(data, 4)
        ints = _align(pos, 8)
        scan, episode, x, y, z, radius = _FIXED.unpack_from(data, ints)
    except struct.error as error:
        raise CdrError(f"PhotonScan: {len(data)} bytes are too short ({error})") from None
    return PhotonScanHead(sec, nanosec, frame_id, scan, episode, (x, y, z), radius), ints + 48


def unpack_photon_scan_head(data: bytes) -> PhotonScanHead:
    """Stamp, frame, scan and episode index, centre and radius of a PhotonScan's CDR,
    without decoding its arrays; CdrError for bytes that are not one."""
    return _photon_scan_head(data)[0]


def unpack_photon_scan(data: bytes) -> PhotonScanView:
    """A PhotonScan's CDR (what a raw subscription receives) as its fields; CdrError for
    bytes that are not one."""
    head, pos = _photon_scan_head(data)
    try:
        (n_angles,) = _U32.unpack_from(data, pos)
        pos += 4
        if n_angles:
            pos = _align(pos, 8)
            angles = struct.unpack_from(f"<{n_angles}d", data, pos)
            pos += 8 * n_angles
        else:
            angles = ()
        pos = _align(pos, 4)
        (n_counts,) = _U32.unpack_from(data, pos)
        counts = struct.unpack_from(f"<{n_counts}I", data, pos + 4)
        (dwell,) = _F64.unpack_from(data, _align(pos + 4 + 4 * n_counts, 8))
    except struct.error as error:
        raise CdrError(f"PhotonScan: {len(data)} bytes are too short ({error})") from None
    return PhotonScanView(*head, angles, counts, dwell)


class PointStampedPacker:
    """A geometry_msgs/PointStamped's CDR in a buffer allocated once per frame_id."""

    def __init__(self, frame_id: str) -> None:
        frame, end = _header_bytes(frame_id)
        self.frame_id = frame_id
        self._point = _align(end, 8)
        self._buf = buf = bytearray(self._point + 24)
        buf[0:4] = ENCAPSULATION
        buf[12:12 + len(frame)] = frame
        self._xyz = struct.Struct("<ddd")

    def pack(self, sec: int, nanosec: int, x: float, y: float, z: float) -> bytes:
        """The message's bytes with this stamp and point (m)."""
        buf = self._buf
        _STAMP.pack_into(buf, 4, sec, nanosec)
        self._xyz.pack_into(buf, self._point, x, y, z)
        return bytes(buf)


class PointStampedView(NamedTuple):
    """The fields of a PointStamped taken from its CDR."""

    sec: int
    nanosec: int
    frame_id: str
    x: float
    y: float
    z: float


_XYZ = struct.Struct("<ddd")


def unpack_point_stamped(data: bytes) -> PointStampedView:
    """A PointStamped's CDR as its fields; CdrError for bytes that are not one."""
    frame_id, pos = _frame(data, "PointStamped")
    try:
        sec, nanosec = _STAMP.unpack_from(data, 4)
        x, y, z = _XYZ.unpack_from(data, _align(pos, 8))
    except struct.error as error:
        raise CdrError(f"PointStamped: {len(data)} bytes are too short ({error})") from None
    return PointStampedView(sec, nanosec, frame_id, x, y, z)

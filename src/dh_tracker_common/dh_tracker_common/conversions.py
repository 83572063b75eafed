"""Message <-> array conversions at the node boundary (nm inside, m on the wire)."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point

__all__ = ["nm_to_point", "ns_to_stamp", "point_to_nm", "stamp_to_ns"]

_NM_PER_M = 1e9


def point_to_nm(point: Point) -> np.ndarray:
    """geometry_msgs/Point (m) to an (3,) array in nm."""
    return np.array([point.x, point.y, point.z]) * _NM_PER_M


def nm_to_point(xyz_nm: np.ndarray) -> Point:
    """(3,) array in nm to geometry_msgs/Point (m)."""
    x, y, z = (float(v) / _NM_PER_M for v in xyz_nm)
    return Point(x=x, y=y, z=z)


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds to builtin_interfaces/Time."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))

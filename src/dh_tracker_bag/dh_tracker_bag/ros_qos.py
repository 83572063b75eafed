"""rclpy QoS profiles <-> rosbag2's (rosbags :class:`Qos`), and the QoS a recorder or a
player uses for a topic, following rosbag2's rules."""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

__all__ = ["from_bag_qos", "recording_qos", "to_bag_qos"]

_INFINITE_NS = 0x7FFFFFFF * 1_000_000_000 + 0xFFFFFFFF


def _time(d: Duration) -> QosTime:
    ns = d.nanoseconds
    if ns <= 0 or ns >= _INFINITE_NS:
        return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def to_bag_qos(p: QoSProfile) -> Qos:
    """An rclpy profile (e.g. a publisher's offered QoS) as rosbag2 stores it."""
    return Qos(
        history=QosHistory(int(p.history)), depth=int(p.depth),
        reliability=QosReliability(int(p.reliability)),
        durability=QosDurability(int(p.durability)),
        deadline=_time(p.deadline), lifespan=_time(p.lifespan),
        liveliness=QosLiveliness(int(p.liveliness)),
        liveliness_lease_duration=_time(p.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(p.avoid_ros_namespace_conventions))


def from_bag_qos(q: Qos, depth: int | None = None) -> QoSProfile:
    """A recorded profile as an rclpy profile for a player's publisher (history, depth,
    reliability, durability; durations left at their defaults)."""
    history = HistoryPolicy.KEEP_ALL if q.history == QosHistory.KEEP_ALL \
        else HistoryPolicy.KEEP_LAST
    reliability = ReliabilityPolicy.BEST_EFFORT if q.reliability == QosReliability.BEST_EFFORT \
        else ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.TRANSIENT_LOCAL \
        if q.durability == QosDurability.TRANSIENT_LOCAL else DurabilityPolicy.VOLATILE
    return QoSProfile(history=history, depth=max(1, depth or q.depth or 10),
                      reliability=reliability, durability=durability,
                      liveliness=LivelinessPolicy.AUTOMATIC)


def recording_qos(offered: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """rosbag2's adaptation: reliable if every publisher is reliable, transient local if
    every publisher is, keep last ``depth``."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE
                                     for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

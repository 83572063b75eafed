"""QoS profiles in rosbag2's metadata format (version 9), independent of rclpy.

A profile is a rosbags :class:`~rosbags.interfaces.Qos`; rosbag2 stores a topic's offered
profiles as a YAML list of dicts (``history: keep_last``, ``depth: 1000``, ...), both in
metadata.yaml and in the MCAP channel's ``offered_qos_profiles`` metadata string.
"""

from __future__ import annotations

from collections.abc import Sequence

import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

__all__ = ["Qos", "make_qos", "qos_from_yaml", "qos_to_list", "qos_to_yaml"]

_INFINITE = QosTime(0x7FFFFFFF, 0xFFFFFFFF)   # rmw's "infinite" duration, as rosbag2 writes it


def make_qos(*, reliable: bool = True, transient_local: bool = False, depth: int = 10,
             keep_all: bool = False) -> Qos:
    """A profile with rosbag2's defaults for the durations (infinite) and liveliness."""
    return Qos(
        history=QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
        depth=int(depth),
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


def qos_to_list(profiles: Sequence[Qos]) -> list[dict]:
    """Profiles as metadata.yaml (version 9) holds them."""
    return dump_qos_v9(list(profiles))


def qos_to_yaml(profiles: Sequence[Qos]) -> str:
    """Profiles as the MCAP channel metadata string ``offered_qos_profiles``."""
    if not profiles:
        return ""
    return yaml.safe_dump(qos_to_list(profiles), default_flow_style=False, sort_keys=False).strip()


def qos_from_yaml(text: str | list) -> list[Qos]:
    """Parse either form (the YAML string of an MCAP channel, or metadata.yaml's list);
    an empty string gives no profiles."""
    if isinstance(text, str) and not text.strip():
        return []
    return parse_qos(text)

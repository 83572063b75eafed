"""The live view's topics, QoS and messages: what the viewer nodes publish, off the loop.

* ``viewer/tracker`` (visualization_msgs/MarkerArray, tracker_viewer): scan centre and
  its trail, the scan's points coloured by counts, the two lobes, the command, a text.
* ``viewer/lobe_counts`` (geometry_msgs/Vector3Stamped, tracker_viewer): x, y the counts
  on each lobe's side of the scan, z the total, counts.
* ``viewer/loop`` (geometry_msgs/Vector3Stamped, tracker_viewer), from loop/timing: x the
  mean delay, scans; y the deadline-miss fraction; z the smallest slack, s.
* ``viewer/sim`` (visualization_msgs/MarkerArray, sim_viewer): the particle (ground
  truth) and its trail, the error from the scan centre, a text with T and E_xy.
* ``viewer/error`` (geometry_msgs/Vector3Stamped, sim_viewer): particle - scan centre, m
  (x, y lateral, z axial).

All at the display rate (``display_rate_hz``, default 30 Hz), stamped with the scan they
show.
Markers are drawn in the frame ``viewer_um`` (DISPLAY_UNITS_PER_M: 1 um = 1 display unit).

The viewers read the loop's 2 kHz topics through a :class:`Tap`: best-effort, keep-last
subscriptions on a node no executor spins, from which a display-rate timer takes the
newest sample. A best-effort reader sends no acknowledgements, so the loop's reliable
writers never wait for or resend to it; DDS overwrites the one sample it keeps, so no
Python code runs (and nothing is deserialized) per loop message, only per display tick.
They publish reliable keep-last (RViz and Foxglove subscribe reliable by default; a
keep-last writer never blocks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .core.view import Marker

__all__ = [
    "ERROR",
    "FRAME_ID",
    "LOBE_COUNTS",
    "LOOP",
    "SIM_MARKERS",
    "TRACKER_MARKERS",
    "VIEW_QOS",
    "VIEW_TOPICS",
    "WATCH_QOS",
    "Tap",
    "marker_array",
    "vector3_stamped",
]

TRACKER_MARKERS = "viewer/tracker"
LOBE_COUNTS = "viewer/lobe_counts"
LOOP = "viewer/loop"
SIM_MARKERS = "viewer/sim"
ERROR = "viewer/error"
#: every topic a viewer publishes
VIEW_TOPICS = (TRACKER_MARKERS, LOBE_COUNTS, LOOP, SIM_MARKERS, ERROR)
#: the markers' frame: display units (DISPLAY_UNITS_PER_M per metre)
FRAME_ID = "viewer_um"

#: how a viewer reads a loop topic: the newest sample only, never acknowledged
WATCH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
#: how a viewer publishes
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

_TYPES = {"sphere": 2, "line_strip": 4, "line_list": 5, "sphere_list": 7, "text": 9}


def _colour(rgba: Sequence[float]) -> Any:
    from std_msgs.msg import ColorRGBA

    r, g, b, a = (float(v) for v in rgba)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def marker_array(markers: Sequence[Marker], stamp: Any, frame_id: str = FRAME_ID) -> Any:
    """``visualization_msgs/MarkerArray`` of ``markers`` (already in display units)."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker as MarkerMsg
    from visualization_msgs.msg import MarkerArray

    out = MarkerArray()
    for m in markers:
        msg = MarkerMsg()
        msg.header.stamp = stamp
        msg.header.frame_id = frame_id
        msg.ns, msg.id, msg.type, msg.action = m.ns, int(m.id), _TYPES[m.kind], 0
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (
            float(v) for v in m.position)
        msg.pose.orientation.w = 1.0
        msg.scale.x, msg.scale.y, msg.scale.z = (max(float(v), 1e-6) for v in m.scale)
        msg.color = _colour(m.colour)
        msg.frame_locked = False
        if m.points is not None:
            msg.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                          for p in m.points]
        if m.colours is not None:
            msg.colors = [_colour(c) for c in m.colours]
        msg.text = m.text
        out.markers.append(msg)
    return out


def vector3_stamped(stamp: Any, xyz: Sequence[float], frame_id: str = "") -> Any:
    """``geometry_msgs/Vector3Stamped`` with ``xyz`` (NaN where a value is unknown)."""
    from geometry_msgs.msg import Vector3Stamped

    msg = Vector3Stamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.vector.x, msg.vector.y, msg.vector.z = (
        float(v) if v is not None else math.nan for v in xyz)
    return msg


class Tap:
    """Subscriptions that no executor spins: :meth:`take` reads what DDS kept for them.

    They live on a node of their own (``<name>_tap``, without the process's command-line
    arguments, so a ``__node`` remapping does not clash with the viewer's name) that is
    never added to an executor: a loop message wakes no Python thread. Each subscription
    keeps the newest ``depth`` samples (best effort, volatile, unless ``qos`` says
    otherwise: a reader that needs every message, a recorder or a supervisor, subscribes
    reliable with a depth that covers the time between two takes).
    """

    def __init__(self, node: Any) -> None:
        import rclpy

        self.node = rclpy.create_node(f"{node.get_name()}_tap", context=node.context,
                                      namespace=node.get_namespace(),
                                      use_global_arguments=False, enable_rosout=False,
                                      start_parameter_services=False)
        self._subs: dict[str, Any] = {}

    def subscribe(self, msg_type: Any, topic: str, depth: int = 1, raw: bool = False,
                  qos: Any = None) -> None:
        """Keep the newest ``depth`` samples of ``topic`` (``raw``: as CDR bytes, taken
        without deserializing them; ``qos``: this profile instead)."""
        if qos is None:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
        self._subs[topic] = self.node.create_subscription(msg_type, topic, _ignore, qos,
                                                          raw=raw)

    def take(self, topic: str) -> list[Any]:
        """Every sample kept for ``topic`` since the last take, oldest first."""
        sub = self._subs[topic]
        out = []
        with sub.handle:
            while True:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    return out
                out.append(got[0])

    def take_timed(self, topic: str, limit: int = 1 << 30, stamp: str = "received_timestamp"
                   ) -> list[tuple[Any, int]]:
        """At most ``limit`` samples of ``topic``, oldest first, each with the time DDS
        received it (``received_timestamp``, ns, system clock) or, with
        ``stamp="source_timestamp"``, the time its writer published it."""
        sub = self._subs[topic]
        out = []
        with sub.handle:
            while len(out) < limit:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                out.append((got[0], int(got[1][stamp])))
        return out

    def newest(self, topic: str) -> Any | None:
        """The newest sample of ``topic`` since the last take, or None."""
        got = self.take(topic)
        return got[-1] if got else None

    def destroy(self) -> None:
        self.node.destroy_node()


def _ignore(_msg: Any) -> None:
    """Never called: the tap's node is not spun."""

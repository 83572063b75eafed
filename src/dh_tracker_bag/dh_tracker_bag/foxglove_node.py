"""foxglove: a live Foxglove connection without foxglove_bridge (not in the wheels).

Serves the Foxglove WebSocket protocol with the ``foxglove-sdk`` server (``ws://HOST:PORT``,
loopback by default) and forwards ROS topics to it unchanged: each topic is subscribed raw
once it has a publisher, advertised as a channel with encoding ``cdr`` and its ``ros2msg``
schema (the .msg text with its dependencies, as in the project's bags), and every message's
CDR bytes are sent to the clients subscribed to it. Foxglove decodes them as it decodes an
MCAP bag, so the shipped layout works for both.

``topics`` (default: the viewer's topics, the episode events and results, loop/timing)
selects what is served; ``max_rate_hz`` drops messages of a topic that come sooner than
1/max_rate_hz after the last one sent (0: every message). It reads best effort (transient
local where every publisher is), so it never holds a publisher back.

The server starts listening once every topic in ``topics`` has its channel, or
``serve_after_s`` after the bridge started if some have not appeared by then. A client that
connects while the server adds channels can be told of a channel that its own connection
does not know yet, and its subscription to it is refused ("unknown channel";
bench/bench_foxglove_connect.py counts how often). Foxglove does not ask again, so that
panel would stay empty.

    ros2 run dh_tracker_bag foxglove --ros-args -p port:=8765
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dh_tracker_common.core.validation import ConfigError
from dh_tracker_common.params import Param, declare, run_node

from .core import BagError, make_typestore
from .core.typestore import ensure_types, msgdef_and_hash
from .msg_types import message_class
from .recorder_node import parse_topic_list

__all__ = ["DEFAULT_TOPICS", "FOXGLOVE_PARAMS", "FoxgloveBridge", "main"]

#: what the live view needs (dh_tracker_common.view topics, plus events and loop timing)
DEFAULT_TOPICS = ("/viewer/tracker", "/viewer/sim", "/viewer/error", "/viewer/lobe_counts",
                  "/viewer/loop", "/episode/event", "/episode/result", "/loop/timing")

FOXGLOVE_PARAMS = (
    Param("host", "127.0.0.1", "address the WebSocket server binds (loopback by default; "
          "0.0.0.0 serves every interface)", read_only=True),
    Param("port", 8765, "WebSocket port (0: any free port, logged)", 0, 65535,
          read_only=True),
    Param("topics", ",".join(DEFAULT_TOPICS), "comma-separated topics to serve",
          read_only=True),
    Param("max_rate_hz", 0.0, "at most this many messages per topic per second, Hz "
          "(0: every message)", 0.0, 1e6),
    Param("discovery_period_s", 0.2, "how often new topics are looked for, s", 0.01, 60.0,
          read_only=True),
    Param("serve_after_s", 5.0, "the server starts once every topic is served, or this long "
          "after the bridge started, s", 0.0, 3600.0, read_only=True),
)


class FoxgloveBridge(Node):
    """Forwards raw ROS messages to a foxglove-sdk WebSocket server."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("foxglove", **kwargs)
        import foxglove

        self._fg = foxglove
        v = declare(self, FOXGLOVE_PARAMS)
        self._wanted = list(dict.fromkeys(parse_topic_list(v["topics"])))
        self._min_gap_ns = int(1e9 / v["max_rate_hz"]) if v["max_rate_hz"] > 0 else 0
        self._fg_context = foxglove.Context()
        self._host, self._port = v["host"], int(v["port"])
        self.server: Any = None
        self.port: int | None = None
        self._serve_at = time.monotonic() + v["serve_after_s"]
        self._store = make_typestore()
        self._subs: dict[str, Any] = {}
        self._channels: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self.forwarded = 0
        self.create_timer(v["discovery_period_s"], self._discover)
        self._discover()

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or topic not in self._wanted:
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if len(types) != 1 or not pubs:
                continue
            self._subscribe(topic, types[0], pubs)
        if self.server is None:
            waiting = [t for t in self._wanted if t not in self._subs and t not in self._skipped]
            if not waiting or time.monotonic() >= self._serve_at:
                self._serve(waiting)

    def _serve(self, waiting: list[str]) -> None:
        """Start the WebSocket server; ``waiting``: the topics not served yet."""
        try:
            self.server = self._fg.start_server(name="dh-tracker", host=self._host,
                                                port=self._port, context=self._fg_context)
        except Exception as error:   # the SDK raises its own error for a port in use
            raise ConfigError(f"foxglove: cannot serve on {self._host}:{self._port}: "
                              f"{error}") from None
        self.port = self.server.port
        self.get_logger().info(
            f"Foxglove WebSocket server on ws://{self._host}:{self.port} serving "
            f"{', '.join(self._subs) or 'nothing yet'}"
            + (f"; not yet published: {', '.join(waiting)}" if waiting else ""))

    def _subscribe(self, topic: str, msgtype: str, pubs: list[Any]) -> None:
        try:
            cls = message_class(msgtype)
            missing = ensure_types(self._store, [msgtype])
            if missing:
                raise ValueError(f"no message definition of {missing[0]}")
            text, _ = msgdef_and_hash(self._store, msgtype)
        except (ValueError, BagError, KeyError) as error:
            self._skipped.add(topic)
            self.get_logger().warn(f"not serving {topic}: {error}")
            return
        schema = self._fg.Schema(name=msgtype, encoding="ros2msg", data=text.encode())
        channel = self._fg.Channel(topic, schema=schema, message_encoding="cdr",
                                   context=self._fg_context)
        latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                      for p in pubs)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100 if latched else 10,
                         reliability=(ReliabilityPolicy.RELIABLE if latched
                                      else ReliabilityPolicy.BEST_EFFORT),
                         durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                     else DurabilityPolicy.VOLATILE))
        gap = self._min_gap_ns
        last = [0]

        def on_message(data: bytes) -> None:
            now = time.time_ns()
            if gap and now - last[0] < gap:
                return
            last[0] = now
            channel.log(data, log_time=now)
            self.forwarded += 1

        self._channels[topic] = channel
        self._subs[topic] = self.create_subscription(cls, topic, on_message, qos, raw=True)
        self.get_logger().info(f"serving {topic} ({msgtype})")

    def destroy_node(self) -> None:
        if self.server is not None:
            self.server.stop()
        for channel in self._channels.values():
            channel.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(FoxgloveBridge, args)


if __name__ == "__main__":
    main()

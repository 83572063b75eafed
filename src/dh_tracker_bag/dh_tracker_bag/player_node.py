"""player: republish a bag's messages (CDR bytes unchanged) with their original timing.

Message i is published at wall time ``start + (t_i - t_first) / rate`` where ``t`` is the
bag (receive) time, so ``rate`` 2 plays twice as fast. ``start_offset_s`` skips the bag's
first seconds; ``loop`` starts over at the end; ``topics`` selects, ``remap``
(``from:=to,...``) renames; ``start_paused`` waits for the ``~/resume`` service
(``~/pause``, ``~/resume``, ``~/toggle_paused``: std_srvs/Trigger). With ``clock_hz`` > 0 it
publishes the bag time on /clock at that rate, for nodes with ``use_sim_time``.
Each topic is published with the QoS its recorded publishers offered (the first recorded
profile; ``qos_depth`` overrides the depth).

Timing: the publishing thread sleeps until each message is due; measured error is given in
docs/bags.md (test/bag/test_nodes.py checks it stays within 20 ms on this machine).
"""

from __future__ import annotations

import threading
import time
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from dh_tracker_common.core.validation import ConfigError
from dh_tracker_common.params import Param, declare, run_node

from .core import BagError, BagReader
from .msg_types import message_class
from .recorder_node import parse_topic_list
from .ros_qos import from_bag_qos

__all__ = ["PLAYER_PARAMS", "Player", "main", "parse_remap"]

PLAYER_PARAMS = (
    Param("bag", "", "bag directory to play", read_only=True),
    Param("rate", 1.0, "playback speed factor (2: twice as fast)", 0.001, 1000.0,
          read_only=True),
    Param("loop", False, "start over at the end", read_only=True),
    Param("start_offset_s", 0.0, "skip this much of the bag's beginning, s", 0.0, 1e9,
          read_only=True),
    Param("topics", "", "comma-separated topics to play (empty: all)", read_only=True),
    Param("remap", "", "comma-separated from:=to topic renames", read_only=True),
    Param("start_paused", False, "wait for ~/resume before playing", read_only=True),
    Param("clock_hz", 0.0, "publish the bag time on /clock at this rate, Hz (0: off)",
          0.0, 10000.0, read_only=True),
    Param("qos_depth", 0, "publisher depth (0: the recorded publishers' depth)", 0, 1_000_000,
          read_only=True),
    Param("wait_for_subscribers", 0,
          "before playing, wait until every played topic has this many subscribers", 0, 1000,
          read_only=True),
    Param("wait_timeout_s", 30.0, "give up waiting for subscribers after this long, s",
          0.0, 3600.0, read_only=True),
    Param("delay_s", 0.0, "sleep this long before playing, s", 0.0, 3600.0, read_only=True),
    Param("shutdown_when_done", True, "exit after the last message (unless loop)",
          read_only=True),
    Param("ack_timeout_s", 5.0, "at the end, wait this long for subscribers to acknowledge "
          "every reliable message, s", 0.0, 3600.0, read_only=True),
)


def parse_remap(text: str) -> dict[str, str]:
    """``"a:=b, /c:=/d"`` -> ``{"/a": "/b", "/c": "/d"}``.

    Raises:
        ConfigError: an entry without ``:=``.
    """
    out = {}
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        if ":=" not in item:
            raise ConfigError(f"remap entry {item!r}; expected from:=to")
        src, dst = (parse_topic_list(x)[0] if x.strip() else "" for x in item.split(":=", 1))
        if not src or not dst:
            raise ConfigError(f"remap entry {item!r}; expected from:=to with both names")
        out[src] = dst
    return out


class Player(Node):
    """Bag player; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("player", **kwargs)
        v = declare(self, PLAYER_PARAMS)
        self._v = v
        if not v["bag"]:
            raise ConfigError("bag = ''; expected the bag directory to play")
        try:
            self._bag = BagReader(v["bag"])
        except BagError as error:
            raise ConfigError(str(error)) from None
        wanted = set(parse_topic_list(v["topics"]))
        remap = parse_remap(v["remap"])
        infos = {t.topic: t for t in self._bag.topics()}
        if wanted - set(infos):
            raise ConfigError(f"topics {sorted(wanted - set(infos))} are not in the bag "
                              f"{v['bag']} (it has {sorted(infos)})")
        self._topics = sorted(wanted or set(infos))
        self._pubs: dict[str, Any] = {}
        for topic in self._topics:
            info = infos[topic]
            try:
                cls = message_class(info.msgtype)
            except ValueError as error:
                self.get_logger().warn(f"not playing {topic}: {error}")
                continue
            qos = from_bag_qos(info.qos[0], v["qos_depth"] or None) if info.qos \
                else from_bag_qos(_default_qos(), v["qos_depth"] or 1000)
            self._pubs[topic] = self.create_publisher(cls, remap.get(topic, topic), qos)
        self._clock_pub = self.create_publisher(Clock, "/clock", 10) \
            if v["clock_hz"] > 0 else None
        self._paused = threading.Event()
        if v["start_paused"]:
            self._paused.set()
        self._wake = threading.Condition()
        self.create_service(Trigger, "~/pause", self._on_pause)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self.create_service(Trigger, "~/toggle_paused", self._on_toggle)
        self.published = 0
        self.done = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"playing {v['bag']} ({len(self._pubs)} topics) at rate {v['rate']:g}"
            f"{', paused' if v['start_paused'] else ''}")

    # -- services ---------------------------------------------------------------------
    def _set_paused(self, paused: bool) -> None:
        with self._wake:
            if paused:
                self._paused.set()
            else:
                self._paused.clear()
            self._wake.notify_all()

    def _on_pause(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self._set_paused(True)
        res.success, res.message = True, "paused"
        return res

    def _on_resume(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self._set_paused(False)
        res.success, res.message = True, "playing"
        return res

    def _on_toggle(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        return self._on_resume(req, res) if self._paused.is_set() else self._on_pause(req, res)

    # -- playback ---------------------------------------------------------------------
    def _wait_subscribers(self) -> None:
        need = self._v["wait_for_subscribers"]
        if not need:
            return
        deadline = time.monotonic() + self._v["wait_timeout_s"]
        while not self._stop.is_set() and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= need for p in self._pubs.values()):
                return
            time.sleep(0.02)
        self.get_logger().warn(f"playing without {need} subscribers on every topic after "
                               f"{self._v['wait_timeout_s']:g} s")

    def _play(self) -> None:
        try:
            self._wait_subscribers()
            if self._v["delay_s"]:
                time.sleep(self._v["delay_s"])
            while not self._stop.is_set():
                self._play_once()
                if not self._v["loop"]:
                    break
        except Exception as error:  # a corrupt chunk: say so and stop
            self.get_logger().error(f"playback stopped: {error}")
        finally:
            # Reliable samples still unacknowledged would be lost if the process exited now.
            for pub in self._pubs.values():
                pub.wait_for_all_acked(Duration(seconds=self._v["ack_timeout_s"]))
            self.get_logger().info(f"played {self.published} messages")
            self.done = True

    def _play_once(self) -> None:
        rate = self._v["rate"]
        first = self._bag.start_ns + int(self._v["start_offset_s"] * 1e9)
        clock_period = 1.0 / self._v["clock_hz"] if self._clock_pub is not None else 0.0
        next_clock = 0.0
        anchor = time.monotonic()           # wall time of bag time `first`
        for msg in self._bag.messages(self._pubs, start_ns=first):
            if self._stop.is_set():
                return
            if self._paused.is_set():
                paused_at = time.monotonic()
                with self._wake:
                    while self._paused.is_set() and not self._stop.is_set():
                        self._wake.wait(0.1)
                anchor += time.monotonic() - paused_at
            due = anchor + (msg.timestamp_ns - first) * 1e-9 / rate
            while True:
                now = time.monotonic()
                if clock_period and now >= next_clock:
                    bag_ns = first + int((now - anchor) * rate * 1e9)
                    self._publish_clock(min(bag_ns, msg.timestamp_ns))
                    next_clock = now + clock_period
                wait = due - now
                if wait <= 0:
                    break
                time.sleep(min(wait, clock_period) if clock_period else wait)
            self._pubs[msg.topic].publish(msg.data)
            self.published += 1

    def _publish_clock(self, ns: int) -> None:
        m = Clock()
        m.clock.sec, m.clock.nanosec = int(ns // 1_000_000_000), int(ns % 1_000_000_000)
        self._clock_pub.publish(m)  # type: ignore[union-attr]

    def finished(self) -> bool:
        return self.done and bool(self._v["shutdown_when_done"])

    def destroy_node(self) -> None:
        self._stop.set()
        self._set_paused(False)
        self._thread.join(2.0)
        self._bag.close()
        super().destroy_node()


def _default_qos() -> Any:
    from .core import make_qos

    return make_qos(depth=1000)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_bag player``."""
    run_node(Player, args, finished=lambda node: node.finished())


if __name__ == "__main__":
    main()

"""recorder: subscribe raw (serialized) to all or selected topics and write a rosbag2 MCAP bag.

Topics are discovered every ``discovery_period_s``; a topic is subscribed once it has a
publisher (so its offered QoS is known and written to the bag), with rosbag2's QoS rules
(reliable if every publisher is, transient local if every publisher is, keep last ``depth``).
Each message is written with its receive time (ns, the node's clock: system time, or /clock
with ``use_sim_time``) and its CDR bytes unchanged (header stamps included).

With system time (a real-time run) the subscriptions are not spun by the executor: a timer
takes what DDS kept for them every ``take_period_s`` (dh_tracker_common.view.Tap), each
message stamped with the time DDS received it. No Python thread wakes per message: a
real-time loop's ~8,000 messages per second cost the recorder a take and a write each,
where a callback per message (an executor wake-up each) needed more CPU than a loaded
2-core machine had left and lost most of them. With ``use_sim_time`` each
message is written from its own callback at the /clock time it came.

Chunks are closed every ``chunk_interval_s`` (or ``chunk_size_bytes``) and handed to the OS:
a SIGKILL loses at most the open chunk, and ``recover`` rebuilds the bag. SIGINT/SIGTERM
first drain what the DDS readers hold, then close the bag cleanly (MCAP summary +
metadata.yaml).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rclpy.node import Node

from dh_tracker_common.core.validation import ConfigError
from dh_tracker_common.params import Param, declare
from dh_tracker_common.view import Tap

from .core import BagError, BagWriter, make_typestore
from .msg_types import message_class
from .ros_qos import recording_qos, to_bag_qos

__all__ = ["RECORDER_PARAMS", "Recorder", "main", "parse_topic_list"]

#: topics never recorded unless asked for
DEFAULT_EXCLUDED = ("/rosout", "/parameter_events")
#: after SIGINT/SIGTERM: stop draining once no message came for this long, s ...
DRAIN_QUIET_S = 0.3
#: ... or after this long in any case, s
DRAIN_MAX_S = 5.0

RECORDER_PARAMS = (
    Param("output", "", "bag directory to create (empty: bag_<UTC date_time> here)",
          read_only=True),
    Param("topics", "", "comma-separated topics to record (empty: every topic)",
          read_only=True),
    Param("exclude_topics", ",".join(DEFAULT_EXCLUDED),
          "comma-separated topics never recorded", read_only=True),
    Param("depth", 10000, "subscription history depth (keep last), messages: what the DDS "
          "reader buffers while the Python thread is descheduled (5 s at 2 kHz)", 1, 1_000_000,
          read_only=True),
    Param("discovery_period_s", 0.1, "how often new topics are looked for, s", 0.01, 60.0),
    Param("chunk_size_bytes", 786432, "close an MCAP chunk at this size, bytes", 1024, 2**30,
          read_only=True),
    Param("chunk_interval_s", 0.5,
          "close an MCAP chunk at this age, s: at most this much is lost on SIGKILL "
          "(0: by size only)", 0.0, 3600.0, read_only=True),
    Param("compression", "none", "per-chunk compression", choices=("none", "zstd", "lz4"),
          read_only=True),
    Param("fsync", False, "fsync every chunk (survives power loss)", read_only=True),
    Param("max_duration_s", 0.0, "stop and close the bag after this long, s (0: no limit)",
          0.0, 1e7),
    Param("take_period_s", 0.01,
          "system time: take what DDS kept for every topic this often, s (the depth must "
          "cover it)", 0.001, 1.0, read_only=True),
    Param("stats_period_s", 5.0, "log message counts this often, s (0: never)", 0.0, 3600.0),
    Param("subscribe_last", "",
          "subscribe this topic only once every topic of subscribe_last_after is subscribed "
          "(a graph whose first message waits for this subscription then starts with every "
          "topic recorded)", read_only=True),
    Param("subscribe_last_after", "", "comma-separated topics subscribed before "
          "subscribe_last", read_only=True),
    Param("subscribe_last_timeout_s", 10.0,
          "subscribe subscribe_last anyway after this long, s", 0.0, 3600.0, read_only=True),
)


def parse_topic_list(text: str) -> list[str]:
    """``"a, /b"`` -> ``["/a", "/b"]`` (absolute names)."""
    return [t if t.startswith("/") else "/" + t
            for t in (s.strip() for s in text.split(",")) if t]


class Recorder(Node):
    """Raw-subscribing bag recorder; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", **kwargs)
        v = declare(self, RECORDER_PARAMS)
        self._values = v
        out = v["output"] or time.strftime("bag_%Y_%m_%d-%H_%M_%S", time.gmtime())
        self._wanted = set(parse_topic_list(v["topics"]))
        self._excluded = set(parse_topic_list(v["exclude_topics"]))
        last = parse_topic_list(v["subscribe_last"])
        self._last = last[0] if last else None
        self._last_after = set(parse_topic_list(v["subscribe_last_after"]))
        self._store = make_typestore()
        try:
            self.writer = BagWriter(out, chunk_size_bytes=v["chunk_size_bytes"],
                                    chunk_interval_s=v["chunk_interval_s"],
                                    compression=v["compression"], fsync=v["fsync"],
                                    typestore=self._store)
        except BagError as error:
            raise ConfigError(str(error)) from None
        self.path = Path(out)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._subs: dict[str, Any] = {}
        self._skipped: set[str] = set()
        # system time: subscriptions no executor spins, taken by a timer (topic -> channel)
        self._tap: Tap | None = None if self._sim_time else Tap(self)
        self._taken: dict[str, int] = {}
        self.received = 0
        self.done = False
        self._started = time.monotonic()
        self.create_timer(v["discovery_period_s"], self._discover)
        self.create_timer(0.05, self._tick)
        if self._tap is not None:
            self.create_timer(v["take_period_s"], self.take)
        self._last_stats = time.monotonic()
        self._discover()
        what = ", ".join(sorted(self._wanted)) if self._wanted else "every topic"
        left_out = sorted(t for t in self._excluded if t not in DEFAULT_EXCLUDED)
        if not self._wanted and left_out:
            what += " but " + ", ".join(left_out)
        self.get_logger().info(f"recording {what} to {self.path}")

    # -- discovery --------------------------------------------------------------------
    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or topic in self._excluded:
                continue
            if self._wanted and topic not in self._wanted:
                continue
            if topic == self._last and not self._gate_open():
                continue
            if len(types) != 1:
                self._skip(topic, f"it has {len(types)} types ({', '.join(types)})")
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue                     # wait for a publisher: its QoS goes in the bag
            self._subscribe(topic, types[0], [p.qos_profile for p in pubs])

    def _gate_open(self) -> bool:
        waited = time.monotonic() - self._started
        if self._last_after <= set(self._subs):
            return True
        if waited >= self._values["subscribe_last_timeout_s"]:
            missing = ", ".join(sorted(self._last_after - set(self._subs)))
            self.get_logger().warn(f"subscribing {self._last} without {missing} after "
                                   f"{waited:.1f} s", once=True)
            return True
        return False

    def _skip(self, topic: str, why: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warn(f"not recording {topic}: {why}")

    def _subscribe(self, topic: str, msgtype: str, offered: list[Any]) -> None:
        try:
            cls = message_class(msgtype)
            cid = self.writer.add_topic(topic, msgtype, qos=[to_bag_qos(q) for q in offered])
        except (ValueError, BagError) as error:
            self._skip(topic, str(error))
            return
        writer = self.writer
        clock = self.get_clock()
        qos = recording_qos(offered, self._values["depth"])
        if self._tap is not None:
            self._tap.subscribe(cls, topic, raw=True, qos=qos)
            self._taken[topic] = cid
            self._subs[topic] = topic
        else:
            def on_message(data: bytes) -> None:
                writer.write(cid, clock.now().nanoseconds, data)
                self.received += 1
            self._subs[topic] = self.create_subscription(cls, topic, on_message, qos, raw=True)
        self.get_logger().info(f"subscribed {topic} ({msgtype}, {qos.reliability.name.lower()},"
                               f" {qos.durability.name.lower()})")

    def take(self) -> None:
        """System time: write what DDS kept for every topic since the last take."""
        if self._tap is None or self.writer.closed:
            return
        writer = self.writer
        for topic, cid in self._taken.items():
            got = self._tap.take_timed(topic)
            for data, received_ns in got:
                writer.write(cid, received_ns, data)
            self.received += len(got)

    # -- housekeeping -----------------------------------------------------------------
    def _tick(self) -> None:
        if self.writer.closed:
            return
        self.writer.flush_if_due()
        now = time.monotonic()
        period = self._values["stats_period_s"]
        if period and now - self._last_stats >= period:
            self._last_stats = now
            self.get_logger().info(self.stats_line())
        limit = self._values["max_duration_s"]
        if limit and now - self._started >= limit:
            self.done = True

    def stats_line(self) -> str:
        w = self.writer
        return (f"{w.messages_written} messages on {len(self._subs)} topics, "
                f"{w.messages_flushed} in {w.chunks_flushed} completed chunks")

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self.writer.closed:
            return
        self.writer.close()
        counts = ", ".join(f"{t.topic} {t.count}" for t in self.writer.topics.values())
        self.get_logger().info(f"closed {self.path}: {self.writer.messages_written} messages "
                               f"({counts})")

    def destroy_node(self) -> None:
        self.take()
        self.close()
        if self._tap is not None:
            self._tap.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_bag recorder``.

    Unlike :func:`~dh_tracker_common.params.run_node`, SIGINT/SIGTERM do not shut rclpy
    down at once: the recorder first drains what the DDS readers still hold (until no
    message arrives for ``DRAIN_QUIET_S``, at most ``DRAIN_MAX_S``), then closes the bag.
    """
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterValueException, ParameterException

    from dh_tracker_common.params import destroy_nodes, init_ros, make_executor, spin_once_or_stop
    from dh_tracker_common.realtime import configure_process

    # DH_TRACKER_REALTIME_PRIORITY (graph --record beside a SCHED_FIFO loop): before
    # rclpy.init, so that the DDS threads inherit it
    configure_process(name="recorder")
    # SIGINT/SIGTERM set stop.received (a second one raises KeyboardInterrupt: stop
    # draining, but not closing the bag); rclpy's handlers would shut the context down
    # before the drain.
    _, _, stop = init_ros(args)
    node = executor = None
    try:
        node = Recorder()      # declare() refuses an undeclared override first
        executor = make_executor()
        executor.add_node(node)
        while not stop.received and not node.done:
            if not spin_once_or_stop(executor, 0.1):
                break
        deadline = time.monotonic() + DRAIN_MAX_S
        last, quiet_since = node.received, time.monotonic()
        while rclpy.ok() and time.monotonic() < deadline:
            if not spin_once_or_stop(executor, 0.02):
                break
            if node.received != last:
                last, quiet_since = node.received, time.monotonic()
            elif time.monotonic() - quiet_since >= DRAIN_QUIET_S:
                break
    except KeyboardInterrupt:
        pass
    except (ConfigError, InvalidParameterValueException, ParameterException) as error:
        print(f"invalid parameters: {error}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        stop.cleaning_up()
        destroy_nodes([] if node is None else [node], "recorder", executor)
        stop.exiting()


if __name__ == "__main__":
    main()

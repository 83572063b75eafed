"""Write rosbag2 bags (storage ``mcap``, metadata version 9) that survive being killed.

Layout, as ``ros2 bag record -s mcap`` writes it: a directory ``<name>/`` holding
``<name>_0.mcap`` (profile ``ros2``, schemas ``ros2msg`` with their dependencies appended,
CDR messages in chunks, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``,
a ``rosbag2`` metadata record) and ``metadata.yaml``.

The MCAP file is written with the ``mcap`` package's writer (CRC-checked chunks). A chunk is
closed and flushed to the operating system when it holds ``chunk_size_bytes`` or is
``chunk_interval_s`` old, so a process killed with SIGKILL leaves every message of every
completed chunk on disk (the OS keeps what was written; ``fsync`` also covers power loss).
``metadata.yaml`` is written on :meth:`BagWriter.close`; a bag without it was interrupted
and :func:`~dh_tracker_bag.core.recover.recover` rebuilds it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.typesys.store import Typestore

from .errors import BagError
from .qos import Qos, qos_to_list, qos_to_yaml
from .typestore import ensure_types, make_typestore, msgdef_and_hash

__all__ = ["BagWriter", "TopicSpec", "mcap_file_name"]

ROSBAG2_VERSION = 9
LIBRARY = "dh_tracker_bag 0.1.0 (mcap python)"


def mcap_file_name(bag_dir: str | Path) -> str:
    """The storage file of a bag directory, as rosbag2 names it: ``<name>_0.mcap``."""
    return f"{Path(bag_dir).name}_0.mcap"


@dataclass
class TopicSpec:
    """One topic (an MCAP channel) of a bag."""

    channel_id: int
    topic: str
    msgtype: str
    msgdef: str
    rihs01: str
    qos: list[Qos]
    count: int = 0


class BagWriter:
    """A rosbag2 MCAP bag being written; use as a context manager or call :meth:`close`.

    Args:
        path: the bag directory to create (must not exist).
        chunk_size_bytes: close a chunk once it holds this many bytes of records.
        chunk_interval_s: close a chunk once its first message is this old (wall time, s):
            bounds what a SIGKILL can lose. 0 disables the time limit.
        compression: ``"none"``, ``"zstd"`` or ``"lz4"`` (per chunk).
        fsync: fsync after every chunk (survives power loss, costs a disk flush per chunk).
        typestore: types for message definitions and hashes (default: Jazzy + project).
        ros_distro: written into metadata.yaml.

    Raises:
        BagError: the path exists or cannot be created, or an argument is out of range.
    """

    def __init__(self, path: str | Path, *, chunk_size_bytes: int = 768 * 1024,
                 chunk_interval_s: float = 0.5, compression: str = "none", fsync: bool = False,
                 typestore: Typestore | None = None, ros_distro: str = "jazzy",
                 mcap_name: str | None = None) -> None:
        self.path = Path(path)
        if chunk_size_bytes < 1024:
            raise BagError(self.path, f"chunk_size_bytes = {chunk_size_bytes}; expected >= 1024")
        if chunk_interval_s < 0:
            raise BagError(self.path, f"chunk_interval_s = {chunk_interval_s}; expected >= 0")
        kinds = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
        if compression not in kinds:
            raise BagError(self.path, f"compression = {compression!r}; expected one of "
                           f"{', '.join(kinds)}")
        if self.path.exists():
            raise BagError(self.path, "exists already; a bag is never overwritten")
        try:
            self.path.mkdir(parents=True)
        except OSError as error:
            raise BagError(self.path, f"cannot create the bag directory: {error}") from None
        self.mcap_path = self.path / (mcap_name or mcap_file_name(self.path))
        self._store = typestore
        self._chunk_size = int(chunk_size_bytes)
        self._interval = float(chunk_interval_s)
        self._fsync = fsync
        self._distro = ros_distro
        self._compression = compression
        self._file = self.mcap_path.open("xb")
        # The mcap writer's own size limit is a backstop; chunks are closed here (flush()).
        self._mcap = McapWriter(self._file, chunk_size=4 * self._chunk_size,
                                compression=kinds[compression], enable_crcs=True)
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self.topics: dict[int, TopicSpec] = {}
        self._by_name: dict[tuple[str, str], int] = {}
        self._pending_bytes = 0
        self._pending_since = 0.0
        self._pending_msgs = 0
        self.messages_written = 0
        #: messages in completed, flushed chunks: what a SIGKILL now would leave readable
        self.messages_flushed = 0
        self.chunks_flushed = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False

    # -- topics ---------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence[Qos] = (),
                  msgdef: str | None = None, rihs01: str | None = None) -> int:
        """Register a topic; returns its channel id for :meth:`write`.

        ``msgdef`` (ros2msg text with dependencies) and ``rihs01`` default to what the
        typestore generates for ``msgtype``.

        Raises:
            BagError: the type is unknown and no definition was given, or the topic with
                that type is registered already.
        """
        if (topic, msgtype) in self._by_name:
            raise BagError(self.path, f"topic {topic} ({msgtype}) is registered already")
        if msgdef is None or not rihs01:
            store = self._typestore()
            if msgtype not in store.fielddefs and ensure_types(store, [msgtype]):
                if msgdef is None:
                    raise BagError(self.path, f"topic {topic}: message type {msgtype} unknown "
                                   "(no .msg file found); cannot write its definition")
            if msgtype in store.fielddefs:
                gen_def, gen_hash = msgdef_and_hash(store, msgtype)
                msgdef = gen_def if msgdef is None else msgdef
                rihs01 = rihs01 or gen_hash
        assert msgdef is not None
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._mcap.register_schema(msgtype, "ros2msg",
                                                                msgdef.encode())
        metadata = {"offered_qos_profiles": qos_to_yaml(qos), "topic_type_hash": rihs01 or ""}
        cid = self._mcap.register_channel(topic, "cdr", self._schemas[msgtype], metadata)
        self.topics[cid] = TopicSpec(cid, topic, msgtype, msgdef, rihs01 or "", list(qos))
        self._by_name[(topic, msgtype)] = cid
        return cid

    def _typestore(self) -> Typestore:
        if self._store is None:
            self._store = make_typestore()
        return self._store

    # -- messages -------------------------------------------------------------------------
    def write(self, channel_id: int, timestamp_ns: int, data: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        """Append one CDR message; ``timestamp_ns`` is its receive (log) time, ns."""
        spec = self.topics[channel_id]
        self._mcap.add_message(channel_id, timestamp_ns, bytes(data),
                               publish_time_ns if publish_time_ns is not None else timestamp_ns,
                               sequence=spec.count)
        spec.count += 1
        self.messages_written += 1
        if self.start_ns is None or timestamp_ns < self.start_ns:
            self.start_ns = timestamp_ns
        if self.end_ns is None or timestamp_ns > self.end_ns:
            self.end_ns = timestamp_ns
        if self._pending_msgs == 0:
            self._pending_since = time.monotonic()
        self._pending_msgs += 1
        self._pending_bytes += len(data) + 31
        if self._pending_bytes >= self._chunk_size:
            self.flush()
        elif self._interval and time.monotonic() - self._pending_since >= self._interval:
            self.flush()

    def flush_if_due(self) -> bool:
        """Close the pending chunk if it is ``chunk_interval_s`` old; call from a timer so
        quiet topics get flushed too. Returns whether a chunk was written."""
        if self._pending_msgs and self._interval \
                and time.monotonic() - self._pending_since >= self._interval:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the pending chunk and hand it to the operating system (and disk, with
        ``fsync``)."""
        if not self._pending_msgs:
            return
        self._mcap.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self.chunks_flushed += 1
        self.messages_flushed = self.messages_written
        self._pending_msgs = 0
        self._pending_bytes = 0

    # -- closing --------------------------------------------------------------------------
    def metadata(self) -> dict:
        """The ``rosbag2_bagfile_information`` of what was written so far."""
        start = self.start_ns or 0
        duration = (self.end_ns - start) if self.end_ns is not None else 0
        count = self.messages_written
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": int(duration)},
            "starting_time": {"nanoseconds_since_epoch": int(start)},
            "message_count": int(count),
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.topic, "type": t.msgtype,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": qos_to_list(t.qos),
                                    "type_description_hash": t.rihs01},
                 "message_count": t.count}
                for t in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_path.name],
            "files": [{"path": self.mcap_path.name,
                       "starting_time": {"nanoseconds_since_epoch": int(start)},
                       "duration": {"nanoseconds": int(duration)},
                       "message_count": int(count)}],
            "custom_data": None,
            "ros_distro": self._distro,
        }

    def close(self) -> None:
        """Finish the MCAP file (summary, footer) and write metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        self.flush()
        info = self.metadata()
        text = yaml.safe_dump(info, sort_keys=False)
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": text,
                                            "ROS_DISTRO": self._distro})
        self._mcap.finish()
        self._file.close()
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
        tmp.replace(self.path / "metadata.yaml")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

"""Read rosbag2 bags (MCAP or sqlite3, as ``ros2 bag record`` or :class:`BagWriter` wrote
them) through rosbags, with errors that say which file is wrong and how.

Messages are decoded with the definitions embedded in the bag (the Jazzy store fills in
what a bag lacks), so a bag is readable without the packages that recorded it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from .errors import BagError
from .qos import Qos

__all__ = ["BagMessage", "BagReader", "TopicInfo", "check_mcap_file"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int
    serialization_format: str
    qos: tuple[Qos, ...]
    rihs01: str


@dataclass(frozen=True)
class BagMessage:
    """One message: topic, type, receive time (ns) and the CDR bytes."""

    topic: str
    msgtype: str
    timestamp_ns: int
    data: bytes


def check_mcap_file(path: Path) -> str | None:
    """What is structurally wrong with an MCAP file (bad magic, truncated), or None."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(8)
            if size >= 16:
                f.seek(size - 8)
            tail = f.read(8)
    except OSError as error:
        return f"cannot read {path.name}: {error}"
    if head != MCAP_MAGIC:
        return f"{path.name} is not an MCAP file (its first bytes are {head[:8]!r})"
    if size < 16 or tail != MCAP_MAGIC:
        return (f"{path.name} ({size} bytes) is truncated: it has no MCAP footer (the recording "
                "was interrupted, or the file was cut); `recover` rebuilds a valid bag from its "
                "complete chunks")
    return None


class BagReader:
    """An open bag; a context manager.

    Args:
        path: the bag directory (with metadata.yaml), as ``ros2 bag info`` takes it.

    Raises:
        BagError: the bag does not exist, has no metadata.yaml (interrupted recording), or
            its metadata or storage file is truncated or corrupt; the message names the file.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(self.path, "no such bag (expected a rosbag2 bag directory)")
        if self.path.is_file():
            raise BagError(self.path, "is a file; expected the bag directory that holds it "
                           "and metadata.yaml")
        meta = self.path / "metadata.yaml"
        if not meta.is_file():
            mcaps = sorted(p.name for p in self.path.glob("*.mcap"))
            hint = (f"; it holds {', '.join(mcaps)}: the recording was interrupted before it "
                    f"closed; run `recover {self.path}`" if mcaps else "")
            raise BagError(self.path, f"no metadata.yaml: not a rosbag2 bag{hint}")
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            self._files = [self.path / Path(p).name for p in info["relative_file_paths"]]
            self._meta = info
        except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
            raise BagError(meta, f"invalid metadata.yaml: {type(error).__name__}: "
                           f"{error}") from None
        for name in self._files:
            if not name.is_file():
                raise BagError(name, "missing: metadata.yaml lists it as a storage file")
            if name.suffix == ".mcap":
                problem = check_mcap_file(name)
                if problem is not None:
                    raise BagError(name, problem)
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as error:  # rosbags raises ReaderError, YAML or key errors
            raise BagError(self._files[0] if self._files else meta,
                           f"cannot open: {type(error).__name__}: {error}") from None
        self.store = _store_for(self._reader.connections)

    # -- summary --------------------------------------------------------------------------
    @property
    def files(self) -> list[Path]:
        """The storage files."""
        return list(self._files)

    @property
    def storage_id(self) -> str:
        return str(self._meta.get("storage_identifier", ""))

    @property
    def ros_distro(self) -> str:
        return str(self._meta.get("ros_distro") or "")

    @property
    def start_ns(self) -> int:
        return int(self._reader.start_time) if self._reader.message_count else 0

    @property
    def end_ns(self) -> int:
        """Timestamp of the last message, ns (rosbags' end_time is one past it)."""
        return int(self._reader.end_time) - 1 if self._reader.message_count else 0

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns)

    @property
    def message_count(self) -> int:
        return int(self._reader.message_count)

    def topics(self) -> list[TopicInfo]:
        """The bag's topics, in the order they were added."""
        out = {}
        hashes = {t["topic_metadata"]["name"]: t["topic_metadata"].get("type_description_hash",
                                                                         "")
                  for t in self._meta.get("topics_with_message_count", [])}
        for c in self._reader.connections:
            prev = out.get(c.topic)
            count = c.msgcount + (prev.count if prev else 0)
            out[c.topic] = TopicInfo(c.topic, c.msgtype, count, c.ext.serialization_format,
                                     tuple(c.ext.offered_qos_profiles),
                                     c.digest or hashes.get(c.topic, ""))
        return list(out.values())

    # -- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, *, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages in receive-time order, optionally of ``topics`` only and within
        ``[start_ns, stop_ns)``.

        Raises:
            BagError: a chunk is corrupt (CRC mismatch, bad record).
        """
        wanted = None if topics is None else {_absolute(t) for t in topics}
        conns = [c for c in self._reader.connections
                 if wanted is None or c.topic in wanted]
        if not conns:
            return
        try:
            for conn, stamp, data in self._reader.messages(connections=conns, start=start_ns,
                                                           stop=stop_ns):
                yield BagMessage(conn.topic, conn.msgtype, int(stamp), bytes(data))
        except BagError:
            raise
        except Exception as error:
            raise BagError(self.files[0], f"corrupt data: {type(error).__name__}: "
                           f"{error}") from None

    def decode(self, message: BagMessage) -> Any:
        """The message as a rosbags dataclass (fields as in the .msg)."""
        try:
            return self.store.deserialize_cdr(message.data, message.msgtype)
        except Exception as error:
            raise BagError(self.files[0], f"cannot decode a {message.msgtype} message on "
                           f"{message.topic} at {message.timestamp_ns} ns: "
                           f"{type(error).__name__}: {error}") from None

    def read(self, topics: Iterable[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
        """All (timestamp ns, decoded message) of ``topics``, by topic."""
        out: dict[str, list[tuple[int, Any]]] = {}
        for m in self.messages(topics):
            out.setdefault(m.topic, []).append((m.timestamp_ns, self.decode(m)))
        return out

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def _store_for(connections: list[Connection]) -> Typestore:
    """Jazzy store plus every type defined in the bag's schemas."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for c in connections:
        if c.msgtype in store.fielddefs or not c.msgdef.data:
            continue
        try:
            types = get_types_from_msg(c.msgdef.data, c.msgtype)
            store.register({k: v for k, v in types.items() if k not in store.fielddefs})
        except Exception:  # an IDL schema or a conflicting definition: decoding will say
            continue
    return store

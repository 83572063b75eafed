"""Rebuild a valid bag from an MCAP file whose recording was killed (no footer, no
metadata.yaml), keeping every message of every complete, CRC-valid chunk.

The MCAP file is read record by record; reading stops at the first record that is cut off
or fails its CRC. Schemas, channels (with their QoS and type hash metadata) and messages
read so far are written to a new MCAP file that replaces the old one, which is kept as
``<name>.mcap.interrupted``; then metadata.yaml is written.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from .errors import BagError
from .qos import qos_from_yaml
from .reader import MCAP_MAGIC, check_mcap_file
from .writer import BagWriter

__all__ = ["RecoverResult", "recover"]


@dataclass(frozen=True)
class RecoverResult:
    """What :func:`recover` did."""

    path: Path
    messages: int
    topics: dict[str, int]
    stopped_at: str          #: why reading stopped ("end of file" or the problem found)
    backup: Path | None      #: the original file, kept


def _find_mcap(bag: Path) -> Path:
    if bag.is_file():
        raise BagError(bag, "is a file; expected the bag directory")
    mcaps = sorted(bag.glob("*.mcap"))
    if not mcaps:
        raise BagError(bag, "holds no .mcap file to recover")
    if len(mcaps) > 1:
        raise BagError(bag, f"holds {len(mcaps)} .mcap files ({', '.join(p.name for p in mcaps)}); "
                       "recover handles one")
    return mcaps[0]


def recover(path: str | Path, *, force: bool = False) -> RecoverResult:
    """Recover the bag directory ``path`` in place.

    Args:
        force: rewrite even a bag that looks complete (has metadata.yaml and an MCAP footer).

    Raises:
        BagError: no MCAP file, not an MCAP file, or nothing is wrong (unless ``force``).
    """
    bag = Path(path)
    if not bag.exists():
        raise BagError(bag, "no such bag directory")
    src = _find_mcap(bag)
    problem = check_mcap_file(src)
    if problem is None and (bag / "metadata.yaml").is_file() and not force:
        raise BagError(bag, "is complete (metadata.yaml and an MCAP footer); nothing to recover")
    with src.open("rb") as f:
        if f.read(8) != MCAP_MAGIC:
            raise BagError(src, "is not an MCAP file; cannot recover it")

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    stopped = "end of file"
    try:
        with src.open("rb") as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
    except Exception as error:  # EndOfFile, CRCValidationError, struct errors: stop here
        stopped = f"{type(error).__name__}: {error}".rstrip(": ")

    tmp = bag.parent / f".{bag.name}.recovering"
    if tmp.exists():
        shutil.rmtree(tmp)
    writer = BagWriter(tmp, mcap_name=src.name, chunk_interval_s=0.0)
    ids: dict[int, int] = {}
    for cid, ch in channels.items():
        schema = schemas.get(ch.schema_id)
        if schema is None:
            continue
        meta = ch.metadata or {}
        ids[cid] = writer.add_topic(ch.topic, schema.name, qos=qos_from_yaml(
            meta.get("offered_qos_profiles", "")), msgdef=schema.data.decode(),
            rihs01=meta.get("topic_type_hash") or None)
    kept: dict[str, int] = {}
    for m in messages:
        if m.channel_id in ids:
            writer.write(ids[m.channel_id], m.log_time, m.data, m.publish_time)
            topic = channels[m.channel_id].topic
            kept[topic] = kept.get(topic, 0) + 1
    writer.close()
    backup = src.with_name(src.name + ".interrupted")
    src.replace(backup)
    (tmp / src.name).replace(src)
    (tmp / "metadata.yaml").replace(bag / "metadata.yaml")
    shutil.rmtree(tmp)
    return RecoverResult(bag, sum(kept.values()), kept, stopped, backup)

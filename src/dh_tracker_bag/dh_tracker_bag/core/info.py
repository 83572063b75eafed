"""``info``: a bag's summary in the layout of ``ros2 bag info`` (Jazzy)."""

from __future__ import annotations

import time
from pathlib import Path

from .reader import BagReader

__all__ = ["format_info", "human_size"]


def human_size(n_bytes: int) -> str:
    """Bytes as rosbag2 prints them (B, KiB, MiB, GiB)."""
    size = float(n_bytes)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} GiB"


def _stamp(ns: int) -> str:
    sec, rem = divmod(int(ns), 1_000_000_000)
    return f"{time.strftime('%b %e %Y %H:%M:%S', time.gmtime(sec))}.{rem:09d} ({sec}.{rem:09d})"


def format_info(path: str | Path) -> str:
    """The ``ros2 bag info`` text of a bag: files, size, storage, duration, start and end,
    message count and each topic's type, count and serialization format.

    Raises:
        BagError: naming the file, if the bag is missing, interrupted or corrupt.
    """
    with BagReader(path) as bag:
        size = sum(p.stat().st_size for p in Path(path).iterdir() if p.is_file())
        topics = bag.topics()
        width = max((len(t.topic) for t in topics), default=0)
        twidth = max((len(t.msgtype) for t in topics), default=0)
        cwidth = max((len(str(t.count)) for t in topics), default=1)
        lines = [
            "",
            f"Files:             {'  '.join(p.name for p in bag.files)}",
            f"Bag size:          {human_size(size)}",
            f"Storage id:        {bag.storage_id}",
            f"ROS Distro:        {bag.ros_distro}",
            f"Duration:          {bag.duration_ns / 1e9:.9f}s",
            f"Start:             {_stamp(bag.start_ns)}",
            f"End:               {_stamp(bag.end_ns)}",
            f"Messages:          {bag.message_count}",
        ]
        for i, t in enumerate(topics):
            head = "Topic information: " if i == 0 else " " * 19
            lines.append(f"{head}Topic: {t.topic:<{width}} | Type: {t.msgtype:<{twidth}} | "
                         f"Count: {t.count:<{cwidth}} | Serialization Format: "
                         f"{t.serialization_format}")
        if not topics:
            lines.append("Topic information: ")
        lines += ["Service:           0", "Service information: "]
    return "\n".join(lines)

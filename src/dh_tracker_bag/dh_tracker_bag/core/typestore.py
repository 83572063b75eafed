"""Message types for (de)serializing CDR without rclpy: rosbags' Jazzy store plus the
interface packages found on disk (the project's own dh_tracker_msgs included).

Types missing from rosbags' built-in Jazzy store are looked up as ``share/<pkg>/msg/<T>.msg``
in every prefix of ``AMENT_PREFIX_PATH``, then in the source tree next to this package
(so the core tests run without a build), and registered with their dependencies.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from .errors import BagError

__all__ = ["ensure_types", "find_msg_file", "make_typestore", "msgdef_and_hash"]

_FIELD_TYPE = re.compile(r"^\s*([A-Za-z][\w/]*)(?:\[[^\]]*\])?(?:<=\d+)?\s+\w")
_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}


def _search_roots(extra: Iterable[str | Path] = ()) -> list[Path]:
    roots = [Path(p) for p in extra]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            roots.append(Path(prefix) / "share")
    # Source tree fallback: src/<pkg>/msg next to src/dh_tracker_bag.
    src = Path(__file__).resolve().parents[3]
    if src.name == "src":
        roots.append(src)
    return roots


def find_msg_file(msgtype: str, extra_dirs: Iterable[str | Path] = ()) -> Path | None:
    """The ``.msg`` file of ``pkg/msg/Type`` on disk, or None."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        return None
    pkg, _, name = parts
    for root in _search_roots(extra_dirs):
        candidate = root / pkg / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _dependencies(text: str, pkg: str) -> list[str]:
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        m = _FIELD_TYPE.match(line)
        if not m or "=" in line.split()[0]:
            continue
        typ = m.group(1)
        if typ in _PRIMITIVES or typ == "time" or typ == "duration":
            continue
        if typ == "Header":
            deps.append("std_msgs/msg/Header")
        elif "/" not in typ:
            deps.append(f"{pkg}/msg/{typ}")
        elif typ.count("/") == 1:
            p, t = typ.split("/")
            deps.append(f"{p}/msg/{t}")
        else:
            deps.append(typ)
    return deps


def ensure_types(store: Typestore, msgtypes: Iterable[str],
                 extra_dirs: Iterable[str | Path] = ()) -> list[str]:
    """Register ``msgtypes`` (``pkg/msg/Type``) and their dependencies from ``.msg`` files
    where the store lacks them. Returns the types it could not find."""
    missing: list[str] = []
    todo = list(msgtypes)
    found: dict[str, str] = {}
    while todo:
        typ = todo.pop()
        if typ in store.fielddefs or typ in found or typ in missing:
            continue
        path = find_msg_file(typ, extra_dirs)
        if path is None:
            missing.append(typ)
            continue
        text = path.read_text()
        found[typ] = text
        todo.extend(_dependencies(text, typ.split("/")[0]))
    types = {}
    for typ, text in found.items():
        types.update(get_types_from_msg(text, typ))
    if types:
        store.register(types)
    return missing


def make_typestore(msgtypes: Iterable[str] = ("dh_tracker_msgs/msg/PhotonScan",
                                              "dh_tracker_msgs/msg/TrackerEstimate",
                                              "dh_tracker_msgs/msg/EpisodeEvent",
                                              "dh_tracker_msgs/msg/EpisodeResult"),
                   extra_dirs: Iterable[str | Path] = ()) -> Typestore:
    """A fresh Jazzy typestore with ``msgtypes`` registered (by default the project's).

    Raises:
        BagError: a requested type was found neither in the store nor on disk.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    missing = ensure_types(store, msgtypes, extra_dirs)
    if missing:
        raise BagError(missing[0], "message definition not found: no share/<pkg>/msg/<Type>.msg "
                       "on AMENT_PREFIX_PATH (source the workspace's env.sh) nor in the source "
                       "tree")
    return store


def msgdef_and_hash(store: Typestore, msgtype: str) -> tuple[str, str]:
    """The rosbag2 message definition (``ros2msg``, dependencies appended) and RIHS01 hash."""
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return msgdef, store.hash_rihs01(msgtype)

"""A raw message taken at a node: its unpacked view, or one throttled log line and None.

The loop's nodes subscribe with ``raw=True`` and unpack the CDR bytes themselves
(:mod:`dh_tracker_common.core.cdr`). Bytes that are not the expected message (a foreign
writer, a truncated sample) must not stop the node: it logs what it dropped, at most once a
second, and goes on with the next message.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from dh_tracker_common.core.cdr import CdrError

__all__ = ["unpack_or_log"]

View = TypeVar("View")

#: at most one line a second for a stream of malformed messages
LOG_THROTTLE_S = 1.0


def unpack_or_log(unpack: Callable[[bytes], View], data: bytes, logger: Any,
                  what: str) -> View | None:
    """``unpack(data)``, or None after logging "dropping a malformed <what>: <why>".

    ``logger`` is a node's logger (``node.get_logger()``); only its ``error`` method with
    ``throttle_duration_sec`` is used.
    """
    try:
        return unpack(data)
    except CdrError as error:
        logger.error(f"dropping a malformed {what}: {error}",
                     throttle_duration_sec=LOG_THROTTLE_S)
        return None

"""Message classes from their ``pkg/msg/Type`` names (what rclpy needs for raw topics)."""

from __future__ import annotations

import importlib

__all__ = ["message_class"]


def message_class(msgtype: str) -> type:
    """The generated Python class of ``pkg/msg/Type``.

    Raises:
        ValueError: the name is malformed or the package is not installed (sourced).
    """
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type {msgtype!r}; expected 'pkg/msg/Type'")
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise ValueError(f"message type {msgtype} is not installed (package {pkg} not found "
                         "on the Python path; source its workspace)") from None

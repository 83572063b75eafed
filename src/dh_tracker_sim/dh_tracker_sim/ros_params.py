"""Declare a node's parameters once, from a table, and validate every change.

Each node lists its parameters as :class:`Param` rows (name with unit, default,
description, range). :func:`declare` declares them with a ``ParameterDescriptor`` carrying
the description and range, and returns their values; :func:`validate_changes` installs a
set-parameters callback that rebuilds the node's core configuration with the proposed
values and refuses the change with the configuration's error message if it is invalid.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from .core.validation import ConfigError

__all__ = ["M_PER_NM", "Param", "declare", "run_node", "validate_changes"]

#: metres per nanometre: parameters are in nm, the wire in m (REP 103)
M_PER_NM = 1e-9

Value = bool | int | float | str


@dataclass(frozen=True)
class Param:
    """One parameter: its name (with unit), default, description and allowed values."""

    name: str
    default: Value
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """The ROS 2 descriptor: description, range and read-only flag."""
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        desc = ParameterDescriptor(name=self.name, description=text, read_only=self.read_only)
        if self.low is not None and self.high is not None:
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                desc.integer_range = [IntegerRange(from_value=int(self.low),
                                                   to_value=int(self.high), step=1)]
            elif isinstance(self.default, float):
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
        return desc

    def check(self, value: Any) -> None:
        """Raise :class:`ConfigError` if ``value`` is not one of ``choices``."""
        if self.choices and value not in self.choices:
            raise ConfigError(f"{self.name} = {value!r} is not allowed; expected one of "
                              f"{', '.join(self.choices)}")


def declare(node: Node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare ``params`` on ``node`` and return ``{name: value}`` after overrides.

    Raises:
        ConfigError: if an override is not one of a parameter's ``choices``.
    """
    values = {}
    for p in params:
        node.declare_parameter(p.name, p.default, p.descriptor())
        values[p.name] = node.get_parameter(p.name).value
        p.check(values[p.name])
    return values


def validate_changes(node: Node, params: Sequence[Param],
                     build: Callable[[dict[str, Any]], object],
                     apply: Callable[[object, dict[str, Any]], None] | None = None) -> None:
    """Refuse parameter changes that ``build`` rejects; hand accepted ones to ``apply``.

    Args:
        build: maps a full ``{name: value}`` dict to the node's core configuration and
            raises :class:`ConfigError` (or ``ValueError``) for invalid values.
        apply: called with the new configuration and values once a change is accepted.
    """
    by_name = {p.name: p for p in params}

    def on_set(changes: list[Parameter]) -> SetParametersResult:
        values = {name: node.get_parameter(name).value for name in by_name}
        for change in changes:
            if change.name in by_name:
                values[change.name] = change.value
        try:
            for change in changes:
                if change.name in by_name:
                    by_name[change.name].check(change.value)
            config = build(values)
        except (ConfigError, ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        if apply is not None:
            apply(config, values)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


def make_executor() -> Any:
    """The executor the nodes spin in.

    rclpy's EventsExecutor (experimental in Jazzy, C++ event queue) when present: it cuts
    the per-message overhead that dominates a 2 kHz loop (bench/bench_graph.py measures
    both). ``DH_TRACKER_EXECUTOR=single`` selects the SingleThreadedExecutor.
    """
    import os

    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("DH_TRACKER_EXECUTOR", "events") == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor()
    return SingleThreadedExecutor()


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *,
             finished: Callable[[Node], bool] | None = None) -> None:
    """The body of every node's ``main()``: init, spin until shutdown (or ``finished``),
    clean up. Invalid parameters end the process with exit code 2 and a message that
    names the parameter."""
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterValueException, ParameterException
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        executor = make_executor()
        executor.add_node(node)
        while rclpy.ok() and not (finished is not None and finished(node)):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, InvalidParameterValueException, ParameterException) as error:
        print(f"invalid parameters: {error}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()

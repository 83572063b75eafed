"""Declare a node's parameters once, from a table, and validate every change.

Each node lists its parameters as :class:`Param` rows (name with unit, default,
description, range). :func:`declare` declares them with a ``ParameterDescriptor`` carrying
the description and range, and returns their values; :func:`validate_changes` installs a
set-parameters callback that rebuilds the node's core configuration with the proposed
values and refuses the change with the configuration's error message if it is invalid.
"""

from __future__ import annotations

import gc
import json
import os
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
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

__all__ = ["M_PER_NM", "CallbackTiming", "Param", "declare", "make_executor", "queue_qos",
           "run_node", "run_nodes", "validate_changes"]

#: environment variable naming a folder: nodes then write per-callback timings there
PROFILE_ENV = "DH_TRACKER_PROFILE"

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


def queue_qos(depth: int, best_effort: bool = False) -> Any:
    """topics.LOOP_QOS (reliable, volatile) with another keep-last depth, for a subscriber
    that wants only the newest messages (depth 1) rather than every one; ``best_effort``:
    a best-effort reader (it matches the reliable writer; it sends no acknowledgements,
    and a sample lost on the way is not repeated, which a loop acting on the newest
    message only does not need)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from .topics import LOOP_QOS

    reliability = ReliabilityPolicy.BEST_EFFORT if best_effort else LOOP_QOS.reliability
    return QoSProfile(history=LOOP_QOS.history, depth=depth, reliability=reliability,
                      durability=LOOP_QOS.durability)


class CallbackTiming:
    """Per-callback wall times of one node, for profiling; a no-op unless enabled.

    ``DH_TRACKER_PROFILE=<folder>`` enables it (:meth:`from_env`): :meth:`wrap` then times
    each call of a callback (``time.perf_counter_ns``), :meth:`sent` / :meth:`answered`
    time a scan's round trip (photon_scan published -> the stage state with its stamp
    received), and :meth:`write` stores the statistics as ``<folder>/<node>.json``.
    Disabled, :meth:`wrap` returns the callback itself: no cost per message.
    """

    def __init__(self, node_name: str, folder: str | None) -> None:
        self.node_name = node_name
        self.folder = folder
        self._samples: dict[str, array] = {}
        self._sent: dict[int, int] = {}
        self._sent_at = array("q")
        self._latency = array("q")

    @classmethod
    def from_env(cls, node_name: str) -> CallbackTiming:
        """Enabled when the environment variable ``DH_TRACKER_PROFILE`` names a folder."""
        return cls(node_name, os.environ.get(PROFILE_ENV) or None)

    @property
    def enabled(self) -> bool:
        return self.folder is not None

    def wrap(self, name: str, callback: Callable[..., Any]) -> Callable[..., Any]:
        """``callback``, timed under ``name`` when enabled."""
        if self.folder is None:
            return callback
        samples = self._samples.setdefault(name, array("q"))
        clock = time.perf_counter_ns

        def timed(*args: Any) -> Any:
            start = clock()
            try:
                return callback(*args)
            finally:
                samples.append(clock() - start)

        return timed

    def samples(self, name: str) -> array | None:
        """An array to append durations (ns) of ``name`` to by hand, or None when disabled."""
        if self.folder is None:
            return None
        return self._samples.setdefault(name, array("q"))

    def sent(self, stamp_ns: int) -> None:
        """A scan with this stamp is being published now."""
        if self.folder is not None:
            now = time.perf_counter_ns()
            self._sent[stamp_ns] = now
            self._sent_at.append(now)
            if len(self._sent) > 100_000:     # states that never came
                self._sent.clear()

    def answered(self, stamp_ns: int) -> None:
        """A stage state with this stamp arrived now."""
        if self.folder is not None:
            start = self._sent.pop(stamp_ns, None)
            if start is not None:
                self._latency.append(time.perf_counter_ns() - start)

    def write(self, **extra: Any) -> Path | None:
        """Write the statistics (us) and ``extra`` values to ``<folder>/<node>.json``."""
        if self.folder is None:
            return None
        import numpy as np

        def stats(values: array) -> dict[str, float]:
            v = np.frombuffer(values, dtype=np.int64) * 1e-3
            if not v.size:
                return {"n": 0}
            return {"n": int(v.size), "mean_us": float(v.mean()),
                    "p50_us": float(np.percentile(v, 50)),
                    "p99_us": float(np.percentile(v, 99)),
                    "p999_us": float(np.percentile(v, 99.9)), "max_us": float(v.max()),
                    "total_s": float(v.sum() * 1e-6)}

        out: dict[str, Any] = {"node": self.node_name,
                               "callbacks": {k: stats(v) for k, v in list(self._samples.items())}}
        if self._latency:
            out["scan_to_state"] = stats(self._latency)
        if len(self._sent_at) > 1:
            span_s = (self._sent_at[-1] - self._sent_at[0]) * 1e-9
            out["scans_sent"] = len(self._sent_at)
            out["scan_rate_hz"] = (len(self._sent_at) - 1) / span_s if span_s > 0 else None
        out.update(extra)
        path = Path(self.folder) / f"{self.node_name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=1))
        return path


def make_executor(context: Any = None) -> Any:
    """The executor the nodes spin in.

    rclpy's EventsExecutor (experimental in Jazzy, C++ event queue) when present: it cuts
    the per-message overhead that dominates a 2 kHz loop (bench/bench_graph.py measures
    both). ``DH_TRACKER_EXECUTOR=single`` selects the SingleThreadedExecutor.
    """
    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("DH_TRACKER_EXECUTOR", "events") == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _time_gc(node: Node) -> None:
    """Profiling (DH_TRACKER_PROFILE): time every garbage collection of the process, as
    ``gc collection (gen N)`` in the first node's timings."""
    timing = getattr(node, "_timing", None)
    if not isinstance(timing, CallbackTiming) or not timing.enabled:
        return
    started: list[int] = [0]

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            started[0] = time.perf_counter_ns()
        else:
            samples = timing.samples(f"gc collection (gen {info.get('generation')})")
            if samples is not None:
                samples.append(time.perf_counter_ns() - started[0])

    gc.callbacks.append(on_gc)


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *,
             finished: Callable[[Node], bool] | None = None) -> None:
    """The body of every node's ``main()``: init, spin until shutdown (or ``finished``),
    clean up. Invalid parameters end the process with exit code 2 and a message that
    names the parameter."""
    run_nodes([(factory, finished)], args)


def run_nodes(nodes: Sequence[tuple[Callable[[], Node], Callable[[Node], bool] | None]],
              args: list[str] | None = None) -> None:
    """Several nodes in one process on one executor (a container): init, spin until
    shutdown or until every node that has a ``finished`` predicate is finished, clean up.
    Each node keeps its own name and reads its own section of the params files.
    Invalid parameters end the process with exit code 2 and a message naming them."""
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterValueException, ParameterException
    from rclpy.executors import ExternalShutdownException

    # SCHED_FIFO / affinity / mlockall when DH_TRACKER_REALTIME_PRIORITY asks for it, before
    # rclpy.init so that the DDS threads inherit it (one warning if refused).
    from .realtime import configure_process

    configure_process(name=os.path.basename(sys.argv[0]))
    rclpy.init(args=args)
    created: list[Node] = []
    try:
        for factory, _ in nodes:
            created.append(factory())
        executor = make_executor()
        for node in created:
            executor.add_node(node)
        watched = [(node, done) for node, (_, done) in zip(created, nodes, strict=True)
                   if done is not None]
        # Everything allocated so far lives as long as the process: keep it out of the
        # garbage collector's generations, so collections during the loop stay short.
        gc.collect()
        gc.freeze()
        # The executor's own loop (C++ for the EventsExecutor) runs until a 20 ms guard
        # timer sees shutdown or every watched node finished: no Python loop per message.
        from rclpy.task import Future

        stop = Future()

        def check() -> None:
            if not stop.done() and (not rclpy.ok() or (
                    watched and all(done(node) for node, done in watched))):
                stop.set_result(True)

        created[0].create_timer(0.02, check)
        _time_gc(created[0])
        while rclpy.ok() and not stop.done():
            executor.spin_until_future_complete(stop, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, InvalidParameterValueException, ParameterException) as error:
        print(f"invalid parameters: {error}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        for node in reversed(created):
            node.destroy_node()
        rclpy.try_shutdown()

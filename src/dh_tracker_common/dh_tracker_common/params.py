"""Declare a node's parameters once, from a table, and validate every change; run nodes.

Each node lists its parameters as :class:`Param` rows (name with unit, default,
description, range). :func:`declare` declares them with a ``ParameterDescriptor`` carrying
the description and range, refuses overrides in the node's own params-file section that it
does not declare (with the closest name), and returns their values;
:func:`validate_changes` installs a set-parameters callback that rebuilds the node's core
configuration with the proposed values and refuses the change with the configuration's
error message if it is invalid. :func:`run_node` / :func:`run_nodes` are every node
process's main loop: params files checked before rclpy reads them, the loopback DDS
profile, SIGINT/SIGTERM as a flag (a clean exit, status 0), acknowledgements awaited before
the process exits.
"""

from __future__ import annotations

import gc
import json
import math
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
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .core.validation import ConfigError

__all__ = ["M_PER_NM", "CallbackTiming", "Param", "StopSignals", "check_overrides",
           "checked_params_files", "declare", "destroy_nodes", "init_ros", "make_executor",
           "queue_qos", "run_node", "run_nodes", "spin_once_or_stop", "spin_until_or_stop",
           "validate_changes"]

#: environment variable naming a folder: nodes then write per-callback timings there
PROFILE_ENV = "DH_TRACKER_PROFILE"

#: metres per nanometre: parameters are in nm, the wire in m (REP 103)
M_PER_NM = 1e-9

Value = bool | int | float | str | tuple[int, ...]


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
        if isinstance(self.default, tuple):       # a list of integers (empty by default)
            desc.type = ParameterType.PARAMETER_INTEGER_ARRAY
        elif self.low is not None and self.high is not None:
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
        """Raise :class:`ConfigError` if ``value`` is not one of ``choices`` (or, for a list
        of integers, if an element is outside [low, high])."""
        if isinstance(self.default, tuple):
            low = -math.inf if self.low is None else self.low
            high = math.inf if self.high is None else self.high
            if not all(isinstance(v, int) and low <= v <= high for v in value):
                raise ConfigError(f"{self.name} = {list(value)!r} is invalid; expected a list "
                                  f"of integers in [{self.low:.0f}, {self.high:.0f}]")
            return
        if self.choices and value not in self.choices:
            raise ConfigError(f"{self.name} = {value!r} is not allowed; expected one of "
                              f"{', '.join(self.choices)}")


#: (arguments, parsed params files) of this process, set by :func:`init_ros`
_PROCESS_ARGS: dict[str, Any] = {}


def declare(node: Node, params: Sequence[Param], also: Sequence[str] = ()) -> dict[str, Any]:
    """Declare ``params`` on ``node`` and return ``{name: value}`` after overrides.

    In a process started by :func:`init_ros` (every node's ``main``), an override in the
    node's own params-file section that is neither in ``params`` nor in ``also`` (names
    the node declares itself afterwards) is refused before the node creates anything.

    Raises:
        ConfigError: if an override is not one of a parameter's ``choices``, or names a
            parameter the node does not declare.
    """
    if _PROCESS_ARGS:
        check_overrides(node, _PROCESS_ARGS["files"], _PROCESS_ARGS["argv"],
                        also=[p.name for p in params] + list(also))
    values = {}
    for p in params:
        # A list of integers is declared by its type (rclpy would take an empty default
        # for a byte array); without an override it stays unset and reads as the default.
        node.declare_parameter(p.name, Parameter.Type.INTEGER_ARRAY
                               if isinstance(p.default, tuple) else p.default, p.descriptor())
        values[p.name] = _value(node, p)
        p.check(values[p.name])
    return values


def _value(node: Node, p: Param) -> Any:
    """The value of declared parameter ``p`` (a list of integers as a tuple; unset: its
    default)."""
    if not isinstance(p.default, tuple):
        return node.get_parameter(p.name).value
    try:
        return tuple(int(v) for v in node.get_parameter(p.name).value)
    except ParameterUninitializedException:
        return p.default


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
        values = {name: _value(node, p) for name, p in by_name.items()}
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
                    "p999_us": float(np.percentile(v, 99.9)),
                    "p9999_us": float(np.percentile(v, 99.99)), "max_us": float(v.max()),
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


def check_overrides(node: Node, files: Sequence[Any], argv: Sequence[str],
                    also: Sequence[str] = ()) -> None:
    """Refuse a node whose own params-file section (or ``-p NODE:NAME:=VALUE``) sets a
    parameter it does not declare: rcl would ignore it silently.

    Raises:
        ConfigError: one line naming each such parameter, where it is set, and the closest
            declared name.
    """
    from .core.params_files import own_overrides, unknown_overrides_message

    overrides = own_overrides(files, argv, node.get_fully_qualified_name())
    declared = list(node.list_parameters([], 0).names) + list(also)
    message = unknown_overrides_message(node.get_name(), overrides, declared)
    if message:
        raise ConfigError(message)


def checked_params_files(argv: Sequence[str]) -> list[Any]:
    """The params files of ``argv``'s ``--ros-args``, parsed; a bad one ends the process
    with exit code 2 and one line (file, line, problem) before rclpy reads it."""
    import sys

    from .core.params_files import check_params_files, params_files_in_args

    try:
        return check_params_files(params_files_in_args(argv))
    except ConfigError as error:
        print(f"invalid params file: {error}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None


class StopSignals:
    """SIGINT/SIGTERM set a flag instead of raising inside a callback.

    rclpy's own handler shuts the context down under running callbacks (``failed to create
    timer: the given context is not valid``, ``publisher's context is invalid``) and raises
    KeyboardInterrupt inside them (``[FATAL] Exception in 'timers' callback`` from the
    EventsExecutor). With this, a spin loop checks :attr:`received` and ends cleanly.

    A further signal raises KeyboardInterrupt while the process still spins (to abandon
    a slow loop or drain), but not once :meth:`cleaning_up` was called: it then only counts
    in :attr:`repeated`, which ends the clean-up's waits early. ``ros2 launch`` sends
    SIGTERM 5 s after the Ctrl-C (SIGINT to its process group) to every process still
    running; a KeyboardInterrupt raised by it in the middle of the clean-up ended a node
    that was slow to exit (a niced supervisor on a busy machine) with exit code -2.
    :meth:`exiting` then ignores a further SIGINT for the rest of the process's exit (the
    interpreter's finalization restores its default action, which would end a clean run
    with -2) and gives SIGTERM its default action back: a process that hangs in its exit
    is still ended by it."""

    def __init__(self) -> None:
        import signal

        self.received = 0
        self.repeated = 0
        self._interrupt = True
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: object) -> None:
        if self.received:
            self.repeated += 1
            if self._interrupt:
                raise KeyboardInterrupt
            return
        self.received = signum

    def cleaning_up(self) -> None:
        """From now on a further signal ends the clean-up's waits instead of raising."""
        self._interrupt = False

    @staticmethod
    def exiting() -> None:
        """The process is exiting: ignore SIGINT, SIGTERM ends it (its default action)."""
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def init_ros(args: Sequence[str] | None) -> tuple[list[str], list[Any], StopSignals]:
    """rclpy.init for a node process: params files checked first (one line on error),
    invalid ROS arguments as one line, and :class:`StopSignals` instead of rclpy's signal
    handlers. Returns the arguments, the parsed params files and the signal flag."""
    import sys

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from .dds import use_loopback_profile

    argv = list(sys.argv if args is None else args)
    files = checked_params_files(argv)
    use_loopback_profile()
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # RCLInvalidROSArgsError and the like: no traceback
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"invalid ROS arguments: {first}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    _PROCESS_ARGS.update(argv=argv, files=files)
    return argv, files, StopSignals()


def _unless_shut_down(spin: Callable[[], object]) -> bool:
    """Run ``spin``; False once the context has been shut down (also when that happened
    during the call and made a callback fail), so the caller stops spinning."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        spin()
    except ExternalShutdownException:
        return False
    except Exception:
        if rclpy.ok():
            raise
        return False
    return rclpy.ok()


def spin_until_or_stop(executor: Any, future: Any, timeout_sec: float) -> bool:
    """``executor.spin_until_future_complete``; False once the context is shut down."""
    return _unless_shut_down(
        lambda: executor.spin_until_future_complete(future, timeout_sec=timeout_sec))


def spin_once_or_stop(executor: Any, timeout_sec: float) -> bool:
    """``executor.spin_once``; False once the context has been shut down (also when that
    happened during the call and made a callback fail), so the caller stops spinning."""
    return _unless_shut_down(lambda: executor.spin_once(timeout_sec=timeout_sec))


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
    SIGINT/SIGTERM or until every node that has a ``finished`` predicate is finished, let
    reliable subscribers acknowledge what the nodes published, clean up (exit status 0).
    Each node keeps its own name and reads its own section of the params files.
    A params file that does not parse, an override a node does not declare, and invalid
    parameters end the process with exit code 2 and one line naming them."""
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterValueException, ParameterException

    # SCHED_FIFO / affinity / mlockall when DH_TRACKER_REALTIME_PRIORITY asks for it, before
    # rclpy.init so that the DDS threads inherit it (one warning if refused).
    from .realtime import configure_process

    configure_process(name=os.path.basename(sys.argv[0]))
    argv, files, stop = init_ros(args)
    created: list[Node] = []
    executor = None
    try:
        for factory, _ in nodes:
            created.append(factory())
            check_overrides(created[-1], files, argv)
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
        # timer sees a stop signal, shutdown or every watched node finished: no Python loop
        # per message (the signal flag is read there and between spins).
        from rclpy.task import Future

        finished = Future()

        def check() -> None:
            if not finished.done() and (stop.received or not rclpy.ok() or (
                    watched and all(done(node) for node, done in watched))):
                finished.set_result(True)

        created[0].create_timer(0.02, check)
        _time_gc(created[0])
        while not stop.received and not finished.done():
            if not spin_until_or_stop(executor, finished, 0.1):
                break
    except KeyboardInterrupt:
        pass
    except (ConfigError, InvalidParameterValueException, ParameterException) as error:
        print(f"invalid parameters: {error}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        stop.cleaning_up()
        wait_for_acks(created, stop=stop)
        destroy_nodes(created, os.path.basename(sys.argv[0]), executor)
        stop.exiting()


def destroy_nodes(nodes: Sequence[Node], name: str, executor: Any = None) -> None:
    """Destroy ``nodes`` (the last destroyed first) and shut rclpy down, with the
    middleware's part bounded by :func:`~dh_tracker_common.teardown.exit_if_stuck`: a
    process whose DDS participant does not come down within
    :data:`~dh_tracker_common.teardown.TEARDOWN_TIMEOUT_S` writes one line, naming
    ``name``, and ends with status 0 (Fast DDS 2.14 can hang there for good).

    Each node's own clean-up, its ``destroy_node`` up to rclpy's, runs first and unbounded
    (a tuner waits for its evaluation, a recorder closes its bag). The participant goes
    with the process's last rcl node, whose finalization waits until nothing holds the node
    or its entities in use. So the ``executor`` the nodes spin in is shut down first (the
    EventsExecutor holds their entities in use until then, and would finalize them when it
    is garbage-collected, outside the bound), and the first node's handle is held in use
    while the nodes are destroyed: the participant is destroyed only inside the bound."""
    import rclpy

    from .teardown import TEARDOWN_TIMEOUT_S, exit_if_stuck

    line = (f"[WARN] [{name}]: the DDS participant was not destroyed within "
            f"{TEARDOWN_TIMEOUT_S:g} s (a Fast DDS 2.14 deadlock); the process ends without "
            "it, with status 0")
    if executor is not None:
        executor.shutdown()
    held = nodes[0].handle if nodes else None
    if held is not None:
        held.__enter__()
    try:
        for node in reversed(nodes):
            node.destroy_node()
    finally:
        with exit_if_stuck(TEARDOWN_TIMEOUT_S, line):
            if held is not None:
                held.__exit__(None, None, None)
            rclpy.try_shutdown()


#: a stopping node waits at most this long for its reliable subscribers' acknowledgements, s
ACK_TIMEOUT_S = 2.0


#: the acknowledgement wait checks for a further stop signal this often, s
ACK_POLL_S = 0.1


def wait_for_acks(nodes: Sequence[Node], timeout_s: float = ACK_TIMEOUT_S,
                  stop: StopSignals | None = None) -> bool:
    """Wait until every reliable subscriber has acknowledged what ``nodes`` published (at
    most ``timeout_s`` in all, and no longer once ``stop`` has seen a further signal):
    messages a subscriber has not received when the process exits are lost (a busy
    recorder lost the last commands of a stopped tracker). True if everything was
    acknowledged."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    repeated = stop.repeated if stop is not None else 0
    for node in nodes:
        for pub in list(node.publishers):
            while True:
                if stop is not None and stop.repeated != repeated:
                    return False
                left = deadline - time.monotonic()
                try:
                    if pub.wait_for_all_acked(Duration(seconds=max(0.0, min(left,
                                                                            ACK_POLL_S)))):
                        break
                except Exception:   # a context already shut down: nothing to wait for
                    return False
                if left <= ACK_POLL_S:
                    return False
    return True

"""A bound on a node process's DDS teardown, which Fast DDS 2.14 can turn into a hang.

ROS 2 Jazzy's default middleware (rmw_fastrtps on Fast DDS 2.14) destroys a process's DDS
participant when its last node is destroyed. That starts with
``DomainParticipant::set_listener(nullptr)``, which waits, with an infinite timeout, until
no discovery callback is running. With the libstdc++ the ROS 2 wheels are built against,
that wait converts its deadline (``steady_clock::time_point::max()``) to the system clock,
the sum overflows to a negative time whose nanoseconds field is negative, and
``pthread_cond_timedwait`` returns EINVAL *without releasing the mutex*. The waiting thread
spins holding it, while the callback it waits for needs that mutex to finish. If a
discovery callback is running at that moment (a peer announcing that its reader is gone:
every process of a graph stopping together), the process never exits and burns a core.
eProsima/Fast-DDS#6513 reports the spin. Measured on a 2-core machine: 1 of 400 node exits,
every process of a lockstep graph given SIGINT at once. The main thread spins inside rclpy
with the GIL held, so no Python code, no thread and no signal handler, runs in the process
again. ``test/graph/test_teardown_deadlock.py`` forces the interleaving with gdb.

:func:`exit_if_stuck` arms two POSIX timers whose expiry calls C functions of the C library
in threads of their own (``SIGEV_THREAD``), so nothing needs the interpreter. If the
guarded block is still running after ``timeout_s``, the first timer writes one line to
standard output and the second ends the process with ``_exit(0)``. Leaving the block in
time deletes both timers. Only Linux (glibc) is covered; elsewhere the block runs
unguarded.

The status is 0 because the node's work is done by then. The runners guard only the
middleware's part of the exit, after every node has finished its own clean-up (results
written, bag closed) and its reliable subscribers have acknowledged what it published
(:func:`dh_tracker_common.params.wait_for_acks`). What the process leaves undone is the
participant's goodbye: peers drop it when its lease expires instead of at once, and Fast
DDS reclaims its shared-memory ports as it does for a killed process.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["TEARDOWN_TIMEOUT_S", "exit_if_stuck"]

#: how long the middleware's part of a node process's exit may take before the process
#: ends without it, s. It takes 0.1-0.6 s when it works (10 processes with 50 endpoints
#: each, exiting together on a loaded 2-core machine). ``ros2 launch`` sends SIGTERM 5 s
#: after a Ctrl-C, and the acknowledgement wait before this part takes at most 2 s.
TEARDOWN_TIMEOUT_S = 2.5

#: time between the line and the exit, which gives the line's thread time to write, s
_LINE_LEAD_S = 0.2

_SIGEV_THREAD = 2
_CLOCK_MONOTONIC = 1
_IONBF = 2


class _SigEvent(ctypes.Structure):
    """``struct sigevent`` (64 bytes on Linux) for ``SIGEV_THREAD``."""

    _fields_ = [("value", ctypes.c_void_p), ("signo", ctypes.c_int),
                ("notify", ctypes.c_int), ("function", ctypes.c_void_p),
                ("attributes", ctypes.c_void_p),
                ("_pad", ctypes.c_byte * (64 - 3 * ctypes.sizeof(ctypes.c_void_p) - 8))]


class _Timespec(ctypes.Structure):
    _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [("interval", _Timespec), ("value", _Timespec)]


class _Timer:
    """A one-shot POSIX timer that calls ``function(argument)`` in a new thread; a buffer
    passed as the argument (its address) is kept alive with the timer."""

    def __init__(self, libc: ctypes.CDLL, function: object, argument: ctypes.Array | None,
                 delay_s: float) -> None:
        self._libc = libc
        self._id = ctypes.c_void_p()
        self._argument = argument
        event = _SigEvent(value=None if argument is None else ctypes.addressof(argument),
                          notify=_SIGEV_THREAD,
                          function=ctypes.cast(function, ctypes.c_void_p).value)
        if libc.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event),
                             ctypes.byref(self._id)) != 0:
            error = ctypes.get_errno()
            raise OSError(error, os.strerror(error))
        sec = int(delay_s)
        when = _ITimerSpec(value=_Timespec(sec, int((delay_s - sec) * 1e9)))
        if libc.timer_settime(self._id, 0, ctypes.byref(when), None) != 0:
            error = ctypes.get_errno()
            libc.timer_delete(self._id)
            raise OSError(error, os.strerror(error))

    def cancel(self) -> None:
        self._libc.timer_delete(self._id)


def _leave_fifo() -> None:
    """Put the calling thread back under normal scheduling (always permitted). Under
    SCHED_FIFO its spin would keep the timers' threads, created with its policy, off a CPU
    it shares with them."""
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def _arm(timeout_s: float, line: str) -> list[_Timer]:
    if not sys.platform.startswith("linux"):
        return []
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.timer_create  # noqa: B018 - in libc since glibc 2.34, in librt before
    except AttributeError:
        libc = ctypes.CDLL("librt.so.1", use_errno=True)
    libc.timer_create.argtypes = [ctypes.c_int, ctypes.POINTER(_SigEvent),
                                  ctypes.POINTER(ctypes.c_void_p)]
    libc.timer_settime.argtypes = [ctypes.c_void_p, ctypes.c_int,
                                   ctypes.POINTER(_ITimerSpec), ctypes.c_void_p]
    libc.timer_delete.argtypes = [ctypes.c_void_p]
    libc.setvbuf.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_size_t]
    _leave_fifo()
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    # The C library's stdout, unbuffered: _exit() flushes nothing.
    libc.setvbuf(ctypes.c_void_p.in_dll(libc, "stdout"), None, _IONBF, 0)
    say = _Timer(libc, libc.puts, ctypes.create_string_buffer(line.encode()), timeout_s)
    try:
        end = _Timer(libc, libc._exit, None, timeout_s + _LINE_LEAD_S)
    except OSError:
        say.cancel()
        raise
    return [say, end]


@contextmanager
def exit_if_stuck(timeout_s: float, line: str) -> Iterator[None]:
    """Run the block; if it is still running after ``timeout_s``, write ``line`` to
    standard output and end the process with status 0, whatever the interpreter is doing
    (see the module's docstring for when that is needed). A system that refuses the timers
    gets one warning on standard error and runs the block unguarded."""
    try:
        timers = _arm(timeout_s, line)
    except OSError as error:
        print(f"warning: no bound on the DDS teardown (POSIX timers: {error})",
              file=sys.stderr, flush=True)
        timers = []
    try:
        yield
    finally:
        for timer in timers:
            timer.cancel()

"""Real-time set-up of a loop process: SCHED_FIFO, CPU affinity, locked memory, no GC pauses.

Pure functions that return whether they succeeded (the style of ros2_control's
``realtime_tools``: ``configure_sched_fifo``, ``lock_memory``, ``set_thread_affinity``), and
:func:`configure_process`, the hook every node process calls before ``rclpy.init`` (so the
Fast DDS threads created afterwards inherit the policy) when the environment asks for it:

* ``DH_TRACKER_REALTIME_PRIORITY=N`` (1-99): SCHED_FIFO at priority N for the process's
  threads, memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``); unset or
  0: normal scheduling. The ``graph --realtime-priority N`` option and the launch argument
  ``realtime_priority:=N`` set it for the loop's processes (instrument, stage, tracker);
* ``DH_TRACKER_CPUS=0,1``: the CPUs the process may run on (unset: all).

When the system refuses (a normal user without ``CAP_SYS_NICE`` / an ``rtprio`` limit, a
container without the capability, RLIMIT_MEMLOCK), the process runs on with normal
scheduling and logs ONE warning that says what was refused and how to allow it.

The loop's processes never busy-wait: every wait is a blocking call (epoll, futex,
clock_nanosleep), so a SCHED_FIFO process cannot starve the machine, and
``/proc/sys/kernel/sched_rt_runtime_us`` (95 % by default) stays as a safety net.

Garbage collection: :func:`freeze_gc` moves everything allocated during start-up out of
the collector's generations (``gc.freeze``), so a collection in the loop only visits the
few objects allocated since; the per-scan code allocates no reference cycles.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from dataclasses import dataclass, field

__all__ = ["CPUS_ENV", "PRIORITY_ENV", "RealtimeReport", "configure_process",
           "configure_sched_fifo", "freeze_gc", "has_realtime_kernel", "lock_memory",
           "set_thread_affinity"]

#: environment variable: SCHED_FIFO priority of the process (1-99; 0 or unset: none)
PRIORITY_ENV = "DH_TRACKER_REALTIME_PRIORITY"
#: environment variable: comma-separated CPUs the process may run on
CPUS_ENV = "DH_TRACKER_CPUS"

_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


def has_realtime_kernel() -> bool:
    """Whether the kernel is PREEMPT_RT (``/sys/kernel/realtime`` reads 1)."""
    try:
        with open("/sys/kernel/realtime") as f:
            return f.read().strip() == "1"
    except OSError:
        return False


def configure_sched_fifo(priority: int, pid: int = 0) -> tuple[bool, str]:
    """SCHED_FIFO at ``priority`` for thread ``pid`` (0: the calling thread; threads it
    creates afterwards inherit it). Returns ``(ok, error message)``."""
    if not 1 <= priority <= 99:
        return False, f"priority {priority} is outside 1-99"
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as error:
        return False, f"sched_setscheduler(SCHED_FIFO, {priority}) failed: {error}"
    return True, ""


def set_thread_affinity(cpus: set[int], pid: int = 0) -> tuple[bool, str]:
    """Restrict thread ``pid`` (0: the calling thread; new threads inherit it) to ``cpus``."""
    try:
        os.sched_setaffinity(pid, cpus)
    except (OSError, ValueError) as error:
        return False, f"sched_setaffinity({sorted(cpus)}) failed: {error}"
    return True, ""


def lock_memory() -> tuple[bool, str]:
    """``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``: no page faults to disk in the
    loop; pages are locked as they are first touched (ONFAULT), so nothing is populated up
    front (Fast DDS reserves large shared-memory segments)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) != 0:
            errno = ctypes.get_errno()
            return False, f"mlockall failed: {os.strerror(errno)}"
    except (OSError, AttributeError) as error:
        return False, f"mlockall unavailable: {error}"
    return True, ""


def freeze_gc() -> None:
    """Collect once, then move every object that exists now out of the collector's
    generations (``gc.freeze``): later collections visit only what the loop allocates."""
    gc.collect()
    gc.freeze()


@dataclass
class RealtimeReport:
    """What :func:`configure_process` asked for and got."""

    priority: int = 0
    fifo: bool = False
    memory_locked: bool = False
    cpus: tuple[int, ...] = ()
    errors: list[str] = field(default_factory=list)

    @property
    def requested(self) -> bool:
        return self.priority > 0 or bool(self.cpus)

    def warning(self) -> str | None:
        """The one warning to print, or None when everything asked for was granted."""
        if not self.errors:
            return None
        return ("real-time set-up refused (" + "; ".join(self.errors) + "): running with "
                "normal scheduling, the loop's latency is then at the mercy of the load. "
                "Allow it with root, CAP_SYS_NICE + CAP_IPC_LOCK, or an 'rtprio 99' and "
                "'memlock unlimited' line in /etc/security/limits.conf; unset "
                f"{PRIORITY_ENV} to silence this")


def _parse_cpus(text: str) -> tuple[int, ...]:
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            lo, hi = part.split("-", 1)
            cpus.update(range(int(lo), int(hi) + 1))
        else:
            cpus.add(int(part))
    return tuple(sorted(cpus))


def configure_process(environ: dict[str, str] | None = None, *,
                      name: str = "", stream: object = None) -> RealtimeReport:
    """The hook of a node process, called before ``rclpy.init``: apply what
    ``DH_TRACKER_REALTIME_PRIORITY`` and ``DH_TRACKER_CPUS`` ask for and print one warning
    (to ``stream``, default stderr) if any of it was refused. Never raises for a refusal."""
    env = os.environ if environ is None else environ
    report = RealtimeReport()
    try:
        report.priority = int(env.get(PRIORITY_ENV, "0") or 0)
    except ValueError:
        report.errors.append(f"{PRIORITY_ENV}={env.get(PRIORITY_ENV)!r} is not an integer")
    try:
        report.cpus = _parse_cpus(env.get(CPUS_ENV, ""))
    except ValueError:
        report.errors.append(f"{CPUS_ENV}={env.get(CPUS_ENV)!r} is not a CPU list")
    if report.cpus:
        ok, error = set_thread_affinity(set(report.cpus))
        if not ok:
            report.errors.append(error)
            report.cpus = ()
    if report.priority > 0:
        report.memory_locked, error = lock_memory()
        if not report.memory_locked:
            report.errors.append(error)
        report.fifo, error = configure_sched_fifo(report.priority)
        if not report.fifo:
            report.errors.append(error)
    text = report.warning()
    if text is not None:
        out = stream if stream is not None else sys.stderr
        prefix = f"[WARN] [{name}]: " if name else "[WARN] "
        print(prefix + text, file=out, flush=True)   # type: ignore[call-overload]
    return report

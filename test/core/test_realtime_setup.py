"""Real-time set-up of a loop process (dh_tracker_common.realtime): SCHED_FIFO where the
system permits it, one clear warning and normal scheduling where it does not."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

from dh_tracker_common import realtime

ROOT = Path(__file__).resolve().parents[2]


def test_nothing_requested_nothing_done_no_warning():
    out = io.StringIO()
    report = realtime.configure_process({}, stream=out)
    assert not report.requested and not report.fifo and out.getvalue() == ""


def test_refused_syscalls_give_one_warning_and_normal_scheduling(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "lock_memory", lambda: (False, "mlockall failed: refused"))
    out = io.StringIO()
    report = realtime.configure_process({realtime.PRIORITY_ENV: "80"}, name="tracker",
                                        stream=out)
    assert report.priority == 80 and not report.fifo and not report.memory_locked
    lines = out.getvalue().splitlines()
    assert len(lines) == 1, lines
    assert "tracker" in lines[0] and "SCHED_FIFO" in lines[0] and "normal scheduling" in lines[0]


def test_bad_values_are_reported_not_raised():
    out = io.StringIO()
    report = realtime.configure_process({realtime.PRIORITY_ENV: "high",
                                         realtime.CPUS_ENV: "x"}, stream=out)
    assert not report.fifo and len(out.getvalue().splitlines()) == 1
    assert realtime.configure_sched_fifo(0) == (False, "priority 0 is outside 1-99")


def test_priority_is_applied_where_permitted_else_the_warning():
    """In a child process (the test process keeps its scheduling): SCHED_FIFO 10 is
    applied when the system permits it (root, CAP_SYS_NICE, rtprio), else one warning."""
    code = ("import os, sys; from dh_tracker_common.realtime import configure_process;"
            "r = configure_process(name='probe');"
            "print('policy', os.sched_getscheduler(0) == os.SCHED_FIFO, r.fifo)")
    env = dict(os.environ, DH_TRACKER_REALTIME_PRIORITY="10",
               PYTHONPATH=os.pathsep.join([str(ROOT / "src/dh_tracker_common"),
                                           os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=60, check=True)
    fifo = "policy True True" in done.stdout
    warnings = [line for line in done.stderr.splitlines() if "real-time set-up refused" in line]
    if fifo:
        assert not warnings
    else:
        assert "policy False False" in done.stdout and len(warnings) == 1

"""The bound on a node process's DDS teardown (dh_tracker_common.teardown): a block still
running after the timeout, even one that holds the GIL in C as Fast DDS's hung participant
teardown does, ends the process with status 0 and one line; a block that ends in time
leaves the process alone."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 0.3
LINE = "[WARN] [probe]: stuck in the teardown"

#: a process that arms the bound, runs BLOCK inside it, then sleeps well past the timeout
#: and exits with status 7
SCRIPT = f"""
import ctypes, re, sys, time
sys.path.insert(0, {str(ROOT / "src" / "dh_tracker_common")!r})
from dh_tracker_common.teardown import exit_if_stuck
print("armed", flush=True)
with exit_if_stuck({TIMEOUT_S}, {LINE!r}):
    BLOCK
time.sleep({10 * TIMEOUT_S})
print("after the block", flush=True)
sys.exit(7)
"""

#: C code that never returns to the interpreter, the GIL held: libc's sleep called through
#: ctypes.PyDLL, and a regular expression that backtracks for hours (a busy C loop)
SLEEP_HOLDING_THE_GIL = "ctypes.PyDLL(None).sleep(60)"
SPIN_HOLDING_THE_GIL = "re.match(r'(a+)+$', 'a' * 40 + 'b')"


def _run(block: str, prefix: list[str] | None = None) -> tuple[subprocess.CompletedProcess,
                                                                  float]:
    started = time.monotonic()
    done = subprocess.run([*(prefix or []), sys.executable, "-c",
                           SCRIPT.replace("BLOCK", block)],
                          capture_output=True, text=True, timeout=60)
    return done, time.monotonic() - started


def test_a_block_stuck_in_c_with_the_gil_ends_the_process_with_status_0_and_one_line():
    done, wall_s = _run(SLEEP_HOLDING_THE_GIL)
    assert done.returncode == 0, done
    assert done.stdout.splitlines() == ["armed", LINE]
    assert done.stderr == ""
    assert wall_s < 30            # the sleep alone would take 60 s


def test_a_block_that_ends_in_time_leaves_the_process_alone():
    done, _ = _run("time.sleep(0.01)")
    assert done.returncode == 7, done
    assert done.stdout.splitlines() == ["armed", "after the block"]


@pytest.mark.skipif(shutil.which("chrt") is None or shutil.which("taskset") is None,
                    reason="needs chrt and taskset")
def test_the_bound_holds_for_a_sched_fifo_process_spinning_on_its_only_cpu():
    """Under SCHED_FIFO the spinning thread would keep the timers' threads, which it
    creates with its own policy and priority, off its only CPU: the bound puts that thread
    back under normal scheduling first."""
    if subprocess.run(["chrt", "-f", "10", "true"], capture_output=True).returncode != 0:
        pytest.skip("SCHED_FIFO not permitted here")
    done, wall_s = _run(SPIN_HOLDING_THE_GIL, ["taskset", "-c", "0", "chrt", "-f", "10"])
    assert done.returncode == 0, done
    assert done.stdout.splitlines() == ["armed", LINE]
    assert wall_s < 30

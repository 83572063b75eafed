"""Fast DDS 2.14's participant-teardown deadlock, forced with gdb in a real node process
(fastdds_deadlock_gdb.py gives the steps): the main thread spins in
``DomainParticipant::set_listener`` holding the mutex that a discovery callback needs to
finish. The node's bound (dh_tracker_common.teardown) ends the process with status 0 and
one line; without the bound the process spins there until it is killed."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dh_tracker_common.teardown import TEARDOWN_TIMEOUT_S

HERE = Path(__file__).resolve().parent
LINE = ("[WARN] [stage]: the DDS participant was not destroyed within 2.5 s (a Fast DDS 2.14 "
        "deadlock); the process ends without it, with status 0")

#: a second participant with a subscription that it destroys on cue: its goodbye is the
#: discovery callback the victim is running when its main thread tears down
PEER = """
import os, sys, rclpy
from std_msgs.msg import String
marks = sys.argv[1]
rclpy.init()
node = rclpy.create_node("peer")
sub = node.create_subscription(String, "deadlock_probe", lambda m: None, 10)
open(os.path.join(marks, "peer_ready"), "w").close()
while not os.path.exists(os.path.join(marks, "remove_reader")):
    rclpy.spin_once(node, timeout_sec=0.01)
node.destroy_subscription(sub)
while not os.path.exists(os.path.join(marks, "end")):
    rclpy.spin_once(node, timeout_sec=0.01)
"""


def _main_thread(pid: int) -> tuple[str, float]:
    """State (R: running or waiting for a CPU, S: sleeping, ...) and user + system CPU
    time, s, of the main thread of process ``pid``."""
    fields = Path(f"/proc/{pid}/task/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return fields[0], (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(shutil.which("gdb") is None, reason="needs gdb")
def test_a_node_in_the_fastdds_teardown_deadlock_ends_with_status_0_and_one_line(graph,
                                                                               tmp_path):
    assert f"{TEARDOWN_TIMEOUT_S:g} s" in LINE
    marks = tmp_path / "marks"
    marks.mkdir()
    victim = graph.start("stage")
    peer = subprocess.Popen([sys.executable, "-c", PEER, str(marks)], env=graph.env)
    debugger = None
    try:
        graph.wait_for((marks / "peer_ready").exists, 60, "the peer")
        graph.wait_for(lambda: "stage ready" in graph.log("stage"), 60, "the stage")
        time.sleep(2.0)                  # the two participants have discovered each other
        debugger = subprocess.Popen(
            ["gdb", "-q", "-nx", "-x", str(HERE / "fastdds_deadlock_gdb.py")],
            env=dict(os.environ, VICTIM_PID=str(victim.pid), MARKS=str(marks)),
            stdin=subprocess.PIPE, stdout=open(tmp_path / "gdb.log", "w"),
            stderr=subprocess.STDOUT)
        try:
            graph.wait_for((marks / "attached").exists, 60, "gdb's attach")
        except AssertionError:
            pytest.skip(f"gdb could not attach: {(tmp_path / 'gdb.log').read_text()[-500:]}")
        victim.send_signal(signal.SIGINT)
        # The bound's threads are held where they write the line and exit.
        for step in ("main_stopped", "cb_stopped", "released", "bound_line", "bound_exit"):
            graph.wait_for((marks / step).exists, 30, step)
        # The main thread spins: it never sleeps (state R in every sample, where a thread
        # blocked on the mutex would be S) and its CPU time grows, by whatever share of a
        # CPU a busy machine gives it.
        _, cpu_before = _main_thread(victim.pid)
        states = []
        for _ in range(25):
            time.sleep(0.02)
            states.append(_main_thread(victim.pid)[0])
        assert victim.poll() is None
        assert set(states) == {"R"}, f"the main thread was not spinning: {states}"
        assert _main_thread(victim.pid)[1] > cpu_before, "the main thread was not spinning"
        (marks / "end").touch()
        assert victim.wait(30) == 0
        assert LINE in graph.log("stage").splitlines()
    finally:
        (marks / "end").touch()
        for proc in (peer, debugger):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()

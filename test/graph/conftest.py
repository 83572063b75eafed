"""Harness for graph tests: real node processes on real DDS, loopback only, own domain."""

from __future__ import annotations

import itertools
import os
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="graph tests need rclpy (run via make test)")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "install"
GRAPH_YAML = ROOT / "config" / "graph.yaml"


def domain_ids(half: int = 0):
    """ROS domains for this test process: ``DH_TEST_DOMAIN_SPAN`` (default 20) of them from
    ``DH_TEST_DOMAIN_BASE`` (default 60), the next span for each pytest-xdist worker (gw0,
    gw1, ...), so that parallel workers never share a domain. The graph harness cycles
    through the first (span - 1) // 2 of them, the bag tests' copy of it (``half=1``)
    through the next as many; the span's last domain is the worker's ROS_DOMAIN_ID
    (test/conftest.py). A domain is taken again only after the graphs of the whole cycle
    have been closed."""
    base = int(os.environ.get("DH_TEST_DOMAIN_BASE", "60"))
    span = int(os.environ.get("DH_TEST_DOMAIN_SPAN", "20"))
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    size = (span - 1) // 2
    first = base + span * int(worker.removeprefix("gw")) + half * size
    if size < 1 or first < 0 or first + size - 1 > 232:
        raise RuntimeError(f"test domains {first}..{first + size - 1} are not a range within "
                           f"0..232 (DH_TEST_DOMAIN_BASE = {base}, DH_TEST_DOMAIN_SPAN = "
                           f"{span}, worker {worker})")
    return itertools.cycle(range(first, first + size))


_domains = domain_ids()

EXECUTABLES = {
    "instrument": INSTALL / "dh_tracker_sim/lib/dh_tracker_sim/instrument",
    "stage": INSTALL / "dh_tracker_sim/lib/dh_tracker_sim/stage",
    "tracker": INSTALL / "dh_tracker_control/lib/dh_tracker_control/tracker",
    "supervisor": INSTALL / "dh_tracker_sim/lib/dh_tracker_sim/supervisor",
    "sim_viewer": INSTALL / "dh_tracker_sim/lib/dh_tracker_sim/sim_viewer",
    "foxglove": INSTALL / "dh_tracker_bag/lib/dh_tracker_bag/foxglove",
}
CONTAINER = INSTALL / "dh_tracker_bringup/lib/dh_tracker_bringup/container"


class Graph:
    """Starts nodes as processes in one ROS domain and collects messages in-process."""

    def __init__(self, tmp_path: Path) -> None:
        self.domain = next(_domains)
        self.tmp = tmp_path
        # A node that crashes in C (a segfault, an abort) leaves its Python stack in its log.
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain),
                        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
                        PYTHONFAULTHANDLER="1")
        self.procs: dict[str, subprocess.Popen] = {}
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("graph_test", context=self.context)
        self.messages: dict[str, list] = defaultdict(list)
        self.listeners: dict[str, object] = {}
        self.lock = threading.Lock()
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self._spin_forever, daemon=True)
        self._spin.start()

    def _spin_forever(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                return

    def listen(self, msg_type, topic: str, qos) -> None:
        def store(msg):
            with self.lock:
                self.messages[topic].append(msg)
        self.listeners[topic] = self.node.create_subscription(msg_type, topic, store, qos)

    def answering(self, pub, topic: str) -> bool:
        """Whether a node that answers ``pub``'s messages on ``topic`` can be sent them: its
        reader has matched ``pub`` and the listener of ``topic`` has matched its writer.
        A volatile writer's messages before its reader matched are never delivered, and a
        node's writer can match after its reader did."""
        return pub.get_subscription_count() > 0 and \
            self.listeners[topic].get_publisher_count() > 0

    def received(self, topic: str) -> list:
        with self.lock:
            return list(self.messages[topic])

    def start(self, name: str, env: dict | None = None, **params) -> subprocess.Popen:
        """Start node ``name`` in a process of its own with ``params``, and ``env`` added
        to the graph's environment."""
        return self._launch(name, [str(EXECUTABLES[name]), "--ros-args", "-r",
                                   f"__node:={name}"], {name: params}, env)

    def start_container(self, nodes, **params_by_node) -> subprocess.Popen:
        """Start several nodes in one ``container`` process (a layout's shared process),
        named ``"+".join(nodes)`` in :attr:`procs` and its log: what a test needs of a
        graph where which process a node is in is not what it checks (three node
        processes fewer than :meth:`start` for each, and the in-process hops are faster)."""
        return self._launch("+".join(nodes), [str(CONTAINER), *nodes, "--ros-args"],
                            params_by_node)

    def _launch(self, name: str, head: list[str], params_by_node: dict,
                env: dict | None = None) -> subprocess.Popen:
        """Run ``head`` with the graph's params file and an overrides file of
        ``params_by_node``, logging to <name>.log; the process is ``procs[name]``."""
        overrides = self.tmp / f"{name}_{len(self.procs)}.yaml"
        overrides.write_text(yaml.safe_dump({node: {"ros__parameters": params}
                                             for node, params in params_by_node.items()}))
        log = open(self.tmp / f"{name}.log", "a")
        cmd = head + ["--params-file", str(GRAPH_YAML), "--params-file", str(overrides)]
        proc = subprocess.Popen(cmd, env=dict(self.env, **(env or {})), stdout=log,
                                stderr=subprocess.STDOUT)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def wait_for(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.05)
        logs = "\n".join(f"--- {n} ({self.state(n)})\n{self.log(n)[-2000:]}"
                         for n in self.procs)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n{logs}")

    def state(self, name: str) -> str:
        """``running``, or how the process ended (its status, or the signal that ended it,
        as the graph command names it)."""
        from dh_tracker_bringup.graph import exit_description

        code = self.procs[name].poll()
        return "running" if code is None else f"ended with {exit_description(code)}"

    @staticmethod
    def child_pid(parent_pid: int, needle: str, timeout_s: float = 60.0) -> int:
        """The pid of a child process of ``parent_pid`` whose command line contains
        ``needle`` (waits up to ``timeout_s`` for it to appear)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for pid in filter(str.isdigit, os.listdir("/proc")):
                try:
                    stat = open(f"/proc/{pid}/stat").read()
                    cmd = open(f"/proc/{pid}/cmdline").read()
                except OSError:
                    continue
                if int(stat.rsplit(")", 1)[1].split()[1]) == parent_pid and needle in cmd:
                    return int(pid)
            time.sleep(0.02)
        raise AssertionError(f"no child {needle} of {parent_pid}")

    def stop(self, name: str | None = None) -> None:
        names = [name] if name else list(self.procs)
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                p.send_signal(2)
        for n in names:
            p = self.procs[n]
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def close(self) -> None:
        self.stop()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._spin.join(2)


def scan_msg(index, counts, centre_m=(0.0, 0.0, 0.0), radius_m=1.2e-6, angles=None):
    """A PhotonScan of ``counts`` (SI units), stamped ``index`` s."""
    import numpy as np
    from geometry_msgs.msg import Point

    from dh_tracker_msgs.msg import PhotonScan

    n = len(counts)
    angles = list(2 * np.pi * np.arange(n) / n) if angles is None else angles
    msg = PhotonScan(scan_index=index, centre=Point(x=centre_m[0], y=centre_m[1], z=centre_m[2]),
                     radius=radius_m, angles=angles, counts=counts, dwell_time=0.5e-3 / n)
    msg.header.stamp.sec = index
    return msg


def make_graph(tmp_path: Path) -> Graph:
    """A :class:`Graph` in the next domain, once the workspace is built (else the test fails).
    For a run that several tests check, build one in a module- or session-scoped fixture
    and close it there (test_graph.py: ``lockstep_run``)."""
    missing = [str(p) for p in EXECUTABLES.values() if not p.exists()]
    if missing:
        pytest.fail(f"workspace not built (missing {missing}); run `make build`")
    return Graph(tmp_path)


@pytest.fixture
def graph(tmp_path):
    g = make_graph(tmp_path)
    yield g
    g.close()

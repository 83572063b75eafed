"""Every node process, as a user starts it: a misspelled parameter in its own params-file
section is refused with the closest name, a params file with a YAML error is one line
(file, line, problem) and no traceback, and SIGINT (Ctrl-C) ends it with status 0 and no
traceback, also mid-episode and mid-tuning."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from dh_tracker_common import topics
from dh_tracker_msgs.msg import PhotonScan

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "install"
GRAPH_YAML = ROOT / "config" / "graph.yaml"


def _exe(package: str, name: str) -> Path:
    return INSTALL / package / "lib" / package / name


#: executable, node (section), a misspelled parameter, the name it should suggest
MISSPELLED = [
    ("dh_tracker_sim", "instrument", "instrument", "scan_radus_nm", "scan_radius_nm"),
    ("dh_tracker_sim", "stage", "stage", "bandwith_xy_hz", "bandwidth_xy_hz"),
    ("dh_tracker_control", "tracker", "tracker", "k3_nm_per_rd", "k3_nm_per_rad"),
    ("dh_tracker_sim", "supervisor", "supervisor", "gama_nm", "gamma_nm"),
    ("dh_tracker_bag", "recorder", "recorder", "outptu", "output"),
    ("dh_tracker_bag", "player", "player", "rat", "rate"),
    ("dh_tracker_tuning", "tuner", "tuner", "swarm_sise", "swarm_size"),
]


def _command(package: str, exe: str, node: str, *files: Path) -> list[str]:
    cmd = [str(_exe(package, exe))]
    if exe == "container":
        cmd += ["instrument", "stage"]
    cmd += ["--ros-args"]
    if exe != "container":
        cmd += ["-r", f"__node:={node}"]
    for f in files:
        cmd += ["--params-file", str(f)]
    return cmd


def _run(cmd: list[str], env: dict, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("package,exe,node,wrong,right", MISSPELLED,
                         ids=[m[1] for m in MISSPELLED])
def test_a_misspelled_parameter_is_refused_with_the_closest_name(graph, tmp_path, package,
                                                                   exe, node, wrong, right):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({node: {"ros__parameters": {wrong: 1}}}))
    out = _run(_command(package, exe, node, GRAPH_YAML, bad), graph.env, tmp_path)
    text = out.stdout + out.stderr
    assert out.returncode == 2, text
    assert f"'{wrong}' ({bad}:3); did you mean {right}?" in text, text
    assert "Traceback" not in text and text.count("\n") == 1, text
    assert list(tmp_path.iterdir()) == [bad]          # nothing created (no bag)


def test_a_misspelled_node_scoped_p_argument_and_a_container_node(graph, tmp_path):
    out = _run([str(_exe("dh_tracker_sim", "instrument")), "--ros-args",
                "-p", "instrument:n_pionts:=20"], graph.env, tmp_path)
    assert out.returncode == 2 and "did you mean n_points?" in out.stderr, out.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("stage:\n  ros__parameters:\n    travel_xy_mm: 1.0\n")
    out = _run(_command("dh_tracker_bringup", "container", "", GRAPH_YAML, bad), graph.env,
               tmp_path)
    assert out.returncode == 2 and "did you mean travel_xy_nm?" in out.stderr, out.stderr


def test_shared_and_other_nodes_sections_are_not_refused(graph, tmp_path):
    """/** entries (shared, e.g. rate_hz) and other nodes' sections are not a node's own."""
    extra = tmp_path / "extra.yaml"
    extra.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"not_mine": 1}},
                                     "tracker": {"ros__parameters": {"whatever": 2}},
                                     "instrument": {"ros__parameters": {"episodes": 1}}}))
    log = tmp_path / "instrument.log"
    proc = subprocess.Popen(_command("dh_tracker_sim", "instrument", "instrument", GRAPH_YAML,
                                     extra), env=graph.env, stdout=open(log, "w"),
                            stderr=subprocess.STDOUT)
    try:
        _wait_until(lambda: "instrument ready" in log.read_text() or proc.poll() is not None,
                    60, "the instrument")
        assert proc.poll() is None, log.read_text()
        _sigint_all({"instrument": proc}, {"instrument": log})
    finally:
        if proc.poll() is None:
            proc.kill()


BROKEN = {
    "syntax": ("instrument:\n  ros__parameters:\n    seed: [1, 2\n", "YAML syntax error"),
    "indent": ("instrument:\n  ros__parameters:\n    seed: 1\n   n_points: 3\n",
               "YAML syntax error"),
    "no section": ("instrument:\n  seed: 1\n", "has no 'ros__parameters:' section"),
    "mixed list": ("instrument:\n  ros__parameters:\n    xs: [1, a]\n", "mixes"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_params_file_is_one_line_for_every_node(graph, tmp_path, case):
    text, problem = BROKEN[case]
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    cases = [m[:3] for m in MISSPELLED] + [("dh_tracker_bringup", "container", "")]
    if case != "syntax":          # every executable for one case, the instrument for all
        cases = cases[:1]
    # the executables side by side (each only reads the file and exits)
    procs = [(exe, subprocess.Popen(_command(package, exe, node, bad), env=graph.env,
                                    cwd=tmp_path, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True))
             for package, exe, node in cases]
    for exe, proc in procs:
        out, _ = proc.communicate(timeout=60)
        lines = out.splitlines()
        assert proc.returncode == 2, (exe, lines)
        assert len(lines) == 1 and lines[0].startswith(f"invalid params file: {bad}:"), \
            (exe, lines)
        assert problem in lines[0], (exe, lines)


def _wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _sigint_all(procs: dict[str, subprocess.Popen], logs: dict[str, Path]) -> None:
    for p in procs.values():
        p.send_signal(signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    for name, p in procs.items():
        log = logs[name].read_text()
        assert p.returncode == 0, (name, p.returncode, log[-3000:])
        for bad in ("Traceback", "[FATAL]", "Exception in"):
            assert bad not in log, (name, log[-3000:])


@pytest.mark.parametrize("layout", ["separate", "single"])
def test_sigint_mid_episode_ends_every_node_with_status_0(graph, tmp_path, layout):
    from dh_tracker_bringup.graph import process_command
    from dh_tracker_bringup.graph_description import processes

    long_run = tmp_path / "long.yaml"
    long_run.write_text(yaml.safe_dump({"instrument": {"ros__parameters": {
        "episode_duration_s": 1000.0}}}))
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    procs, logs = {}, {}
    for proc in processes(layout):
        logs[proc.name] = tmp_path / f"{proc.name}.log"
        procs[proc.name] = subprocess.Popen(
            process_command(proc, [str(GRAPH_YAML), str(long_run)], nice=False),
            env=graph.env, stdout=open(logs[proc.name], "w"), stderr=subprocess.STDOUT)
    logs["recorder"] = tmp_path / "recorder.log"
    procs["recorder"] = subprocess.Popen(
        _command("dh_tracker_bag", "recorder", "recorder") + ["-p", f"output:={tmp_path}/b"],
        env=graph.env, stdout=open(logs["recorder"], "w"), stderr=subprocess.STDOUT)
    try:
        _wait_until(lambda: len(graph.received(topics.PHOTON_SCAN)) > 200, 60, "scans")
        _sigint_all(procs, logs)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert (tmp_path / "b" / "metadata.yaml").exists()       # the recorder closed its bag


def test_sigint_ends_the_player_and_the_tuner_with_status_0(graph, tmp_path):
    from dh_tracker_tuning.episode_bags import library_config, write_episode_bag

    bag = tmp_path / "episode"
    write_episode_bag(bag, seed=1, config=library_config(1.0, 0.25))
    tuner_yaml = tmp_path / "tuner.yaml"
    tuner_yaml.write_text(yaml.safe_dump({"tuner": {"ros__parameters": {
        "output_dir": str(tmp_path / "tuning"), "executor": "serial", "backend": "numpy",
        "duration_s": 0.05, "n_train_episodes": 2, "swarm_size": 4, "max_iter": 100000,
        "velocity_tol": 0.0, "stall_iterations": 0}}}))
    procs, logs = {}, {}
    for name, cmd in {
        "player": _command("dh_tracker_bag", "player", "player")
        + ["-p", f"bag:={bag}", "-p", "loop:=true"],
        "tuner": _command("dh_tracker_tuning", "tuner", "tuner", tuner_yaml),
    }.items():
        logs[name] = tmp_path / f"{name}.log"
        procs[name] = subprocess.Popen(cmd, env=graph.env, stdout=open(logs[name], "w"),
                                       stderr=subprocess.STDOUT)
    try:
        _wait_until(lambda: " PSO 2:" in logs["tuner"].read_text(), 120,
                    "PSO iterations")
        _sigint_all(procs, logs)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()


@pytest.mark.parametrize("layout", ["separate", "single"])
def test_the_graph_command_checks_params_files_before_starting(graph, tmp_path, layout):
    graph_bin = _exe("dh_tracker_bringup", "graph")
    broken, wrong = tmp_path / "broken.yaml", tmp_path / "wrong.yaml"
    broken.write_text(BROKEN["syntax"][0])
    wrong.write_text("instrument:\n  ros__parameters:\n    scan_radus_nm: 1100.0\n")
    for f, expected in ((broken, f"graph: invalid params file: {broken}:"),
                        (wrong, "did you mean scan_radius_nm?")):
        started = time.monotonic()
        out = _run([str(graph_bin), "--layout", layout, "--params-file", str(f)], graph.env,
                   tmp_path)
        lines = (out.stdout + out.stderr).splitlines()
        assert out.returncode == 2 and len(lines) == 1 and expected in lines[0], lines
        assert time.monotonic() - started < 20          # no node was started


def test_the_graph_names_a_killed_node_and_its_signal(graph, tmp_path):
    proc = subprocess.Popen([str(_exe("dh_tracker_bringup", "graph")), "--duration-s", "1000",
                             "--timeout-s", "120"], env=graph.env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        tracker = graph.child_pid(proc.pid, "dh_tracker_control/tracker")
        time.sleep(3.0)
        os.kill(tracker, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err[-2000:]
    assert "graph: node 'tracker' exited unexpectedly with SIGKILL (signal 9)" in err, err
    assert "Traceback" not in err, err


def test_graph_help_shows_defaults_and_what_zero_episodes_means(graph):
    out = _run([str(_exe("dh_tracker_bringup", "graph")), "--help"], graph.env, ROOT)
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    assert "(default: lockstep)" in text and "(default: auto)" in text
    assert "sim_hardware in real time, separate in lockstep" in text
    assert "0: run episodes forever, until Ctrl-C" in text


@pytest.mark.parametrize("layout", ["separate", "single"])
def test_ctrl_c_on_the_graph_command_stops_every_node_cleanly(graph, tmp_path, layout):
    proc = subprocess.Popen([str(_exe("dh_tracker_bringup", "graph")), "--layout", layout,
                             "--duration-s", "1000", "--timeout-s", "120"], env=graph.env,
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        graph.child_pid(proc.pid, "instrument" if layout == "separate" else "container")
        time.sleep(4.0)                                   # mid-episode
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    assert "graph: interrupted, stopping the nodes" in out
    for bad in ("Traceback", "[FATAL]", "Exception in", "exited unexpectedly"):
        assert bad not in out, out[-3000:]


def test_a_context_shut_down_during_spin_once_ends_the_loop_without_a_traceback():
    """params.spin_once_or_stop: a callback that fails because the context was shut down
    under it (`failed to create timer: the given context is not valid`) ends the spin loop;
    the same error with the context still up is a real error and propagates."""
    import rclpy

    from dh_tracker_common.params import spin_once_or_stop

    class ShutDownUnderCallback:
        def spin_once(self, timeout_sec):
            rclpy.shutdown()
            raise RuntimeError("failed to create timer: the given context is not valid")

    class Broken:
        def spin_once(self, timeout_sec):
            raise RuntimeError("a real bug")

    rclpy.init()
    assert spin_once_or_stop(ShutDownUnderCallback(), 0.01) is False
    rclpy.init()
    try:
        with pytest.raises(RuntimeError, match="a real bug"):
            spin_once_or_stop(Broken(), 0.01)
    finally:
        rclpy.try_shutdown()


def test_a_long_lockstep_episode_logs_its_progress_and_leaves_no_temporary_file(graph,
                                                                              tmp_path):
    often = tmp_path / "often.yaml"
    # A progress line comes at a multiple of 200 scans once progress_period_s of wall time
    # has passed: with 0.05 s, one comes unless the 6000 scans take less. They took 0.5 s
    # on a machine at floor 24 M photon samples/s, where a period of 0.5 s gave no line.
    often.write_text("instrument:\n  ros__parameters:\n    progress_period_s: 0.05\n")
    # The command's temporary folder: its overrides are removed at its end; a params file
    # named by its content (graph_description.params_file) stays, written once for all runs
    temp = tmp_path / "temp"
    temp.mkdir()
    out = _run([str(_exe("dh_tracker_bringup", "graph")), "--layout", "single",
                "--duration-s", "3", "--params-file", str(often), "--timeout-s", "120"],
               dict(graph.env, TMPDIR=str(temp)), tmp_path, timeout=150)
    assert out.returncode == 0, out.stderr[-3000:]
    assert [p.name for p in temp.iterdir()
            if not re.fullmatch(r"dh_tracker_params_[0-9a-f]{12}\.yaml", p.name)] == []
    lines = re.findall(r"episode 0: (\d+) of 6000 scans \((\d+)%\), ([\d.]+)x real time",
                       out.stdout + out.stderr)
    assert lines, (out.stdout + out.stderr)[-3000:]
    assert all(0 < int(k) < 6000 for k, _, _ in lines)

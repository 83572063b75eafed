"""The tuner node and the tune command on real processes; the graph runs with tuned params."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dh_tracker_common import topics
from dh_tracker_control.tracker_node import TRACKER_PARAMS
from dh_tracker_msgs.msg import EpisodeResult, PhotonScan, TuningProgress
from dh_tracker_sim.instrument_node import INSTRUMENT_PARAMS
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.evaluator import theta_to_config

BIN = Path(__file__).resolve().parents[2] / "install/dh_tracker_tuning/lib/dh_tracker_tuning"
SMALL = {"duration_s": 0.1, "n_train_episodes": 3, "n_val_episodes": 3, "t_val_s": 0.05,
         "swarm_size": 4, "max_iter": 3, "max_restarts": 0, "refine_maxfev": 4,
         "backend": "numpy", "alpha": 0.001}


def test_tuner_node_reports_progress_and_its_params_drive_the_graph(graph, tmp_path):
    graph.listen(TuningProgress, topics.TUNER_PROGRESS, topics.EVENTS_QOS)
    out = tmp_path / "tuning"
    params = tmp_path / "tuner.yaml"
    params.write_text(yaml.safe_dump({"tuner": {"ros__parameters": dict(
        SMALL, output_dir=str(out), executor="process", workers=2)}}))
    log = open(tmp_path / "tuner.log", "w")
    proc = subprocess.Popen([str(BIN / "tuner"), "--ros-args", "--params-file", str(params)],
                            env=graph.env, stdout=log, stderr=subprocess.STDOUT)
    try:
        assert proc.wait(180) == 0, (tmp_path / "tuner.log").read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    graph.wait_for(lambda: any(m.phase == TuningProgress.PHASE_DONE
                               for m in graph.received(topics.TUNER_PROGRESS)), 10,
                   "the DONE progress report")
    msgs = graph.received(topics.TUNER_PROGRESS)
    pso = [m.iteration for m in msgs if m.phase == TuningProgress.PHASE_PSO]
    assert pso == [1, 2, 3] and all(np.isnan(m.rho) for m in msgs
                                    if m.phase == TuningProgress.PHASE_PSO)
    done = msgs[-1]
    report = json.loads((out / "tuning_report.json").read_text())
    assert done.phase == TuningProgress.PHASE_DONE and done.rho == report["rho"]
    assert done.best_j == report["j_s"] and done.evaluations == report["evaluations"]
    theta = np.array(list(report["theta"].values()))
    assert done.best_r == pytest.approx(theta[1] * 1e-9) and done.best_n_circle_pts == theta[2]
    assert len(report["attempts"][0]["theta_history"]) == 3

    # The tuned YAML names only parameters the nodes declare, and the graph runs with it.
    tuned = yaml.safe_load((out / "tuned_params.yaml").read_text())
    inst, trk = (tuned[n]["ros__parameters"] for n in ("instrument", "tracker"))
    assert set(inst) <= {p.name for p in INSTRUMENT_PARAMS}
    assert set(trk) <= {p.name for p in TRACKER_PARAMS}
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.start_container(("stage", "tracker", "supervisor", "instrument"), tracker=trk,
                          instrument=dict(inst, seed=5, episode_duration_s=0.3,
                                          min_scan_subscribers=3))
    graph.wait_for(lambda: graph.received(topics.EPISODE_RESULT), 60, "the episode result")
    result = graph.received(topics.EPISODE_RESULT)[0]
    assert {len(m.counts) for m in graph.received(topics.PHOTON_SCAN)} == {int(theta[2])}
    # The same episode as the reference runner with the tuned configuration.
    config = theta_to_config(theta, EpisodeConfig(duration_s=0.3))
    ref = run_episodes(config, [5])
    assert result.tracking_time == pytest.approx(ref.metrics.tracking_time_s[0])
    assert result.mean_counts_per_scan == pytest.approx(ref.metrics.mean_counts_per_scan[0])


def _tune(out, *extra, env):
    args = [str(BIN / "tune"), "--output-dir", str(out), "--workers", "2", "--quiet"]
    for k, v in SMALL.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    # SIGINT back to its default: a test run started in the background (`make test &`, a
    # nohup'd script) inherits SIGINT ignored, and Python then installs no Ctrl-C handler
    return subprocess.Popen(args + [*extra, "--max-iter", "6"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def test_tune_command_survives_ctrl_c_and_resumes_identically(graph, tmp_path):
    # the uninterrupted reference run and the run to interrupt at the same time
    ref = _tune(tmp_path / "ref", env=graph.env)
    proc = _tune(tmp_path / "run", env=graph.env)
    ckpt = tmp_path / "run/checkpoints/pso_attempt0.json"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if ckpt.exists() and json.loads(ckpt.read_text())["nit"] >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130
    text = proc.stdout.read()
    assert "interrupted" in text and "resume" in text
    assert not (tmp_path / "run/tuned_params.yaml").exists()
    again = _tune(tmp_path / "run", env=graph.env)
    assert ref.wait(180) == 0, ref.stdout.read()
    assert again.wait(180) == 0
    assert "resuming from" in again.stdout.read()
    a, b = (json.loads((tmp_path / d / "tuning_report.json").read_text()) for d in ("ref", "run"))
    assert a["theta"] == b["theta"] and a["j_s"] == b["j_s"] and a["rho"] == b["rho"]
    assert a["attempts"][0]["theta_history"] == b["attempts"][0]["theta_history"]
    assert yaml.safe_load((tmp_path / "ref/tuned_params.yaml").read_text()) == \
        yaml.safe_load((tmp_path / "run/tuned_params.yaml").read_text())


@pytest.mark.parametrize("override, message", [
    ("executor:=gpu", "executor = 'gpu' is not allowed; expected one of process, serial, dask"),
    ("episodes:=[/nonexistent/bags]", "episodes: '/nonexistent/bags' does not exist"),
    ("diffusion_um2_per_s:=2000.0", "diffusion_um2_per_s"),
])
def test_tuner_node_refuses_bad_parameters_with_exit_code_2(graph, override, message):
    proc = subprocess.run([str(BIN / "tuner"), "--ros-args", "-p", override], env=graph.env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr

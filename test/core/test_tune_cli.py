"""The tune command (in-process): episode bags in, params YAML and report out, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from dh_tracker_tuning.episode_bags import load_episodes, write_library
from dh_tracker_tuning.tune import main, prepare

SMALL = ["--n-val-episodes", "3", "--t-val-s", "0.05", "--swarm-size", "4", "--max-iter", "2",
         "--max-restarts", "0", "--refine-maxfev", "3", "--backend", "numpy",
         "--executor", "serial", "--quiet"]


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    out = tmp_path_factory.mktemp("episodes")
    write_library(out, range(4), [1.0], 0.1, reference_run=False)
    return out / "d_1um2_per_s"


def test_tuning_on_episode_bags_writes_params_and_report(bags, tmp_path, capsys):
    out = tmp_path / "tuning"
    assert main(["--episodes", str(bags), "--output-dir", str(out), *SMALL]) == 0
    assert "tuned: G = " in capsys.readouterr().out
    report = json.loads((out / "tuning_report.json").read_text())
    episodes = load_episodes(bags)
    assert report["training_episodes"]["sources"] == list(episodes.sources)
    assert report["training_episodes"]["seeds"] == episodes.seeds.tolist() == [0, 1, 2, 3]
    assert report["training_episodes"]["duration_s"] == pytest.approx(0.1)
    assert report["diffusion_um2_per_s"] == 1.0 and 0.0 <= report["rho"] <= 1.0
    assert set(report["mae_nm"]) == {"x", "y", "z"} and report["evaluations"] > 0
    j_hist = report["attempts"][0]["j_history"]
    assert len(j_hist) == 2 and j_hist[1] >= j_hist[0] and report["j_s"] >= j_hist[-1]
    tuned = yaml.safe_load((out / "tuned_params.yaml").read_text())
    theta = list(report["theta"].values())
    inst = tuned["instrument"]["ros__parameters"]
    # The project's reading: the paper's R is the scan radius, r_scan the lobe distance.
    assert inst["peak_counts"] == theta[0] and inst["scan_radius_nm"] == theta[1]
    assert inst["n_points"] == theta[2] and inst["lobe_radius_nm"] == theta[3]
    assert tuned["tracker"]["ros__parameters"]["k3_nm_per_rad"] == theta[4]
    assert (out / "tuning_history.png").stat().st_size > 1000
    # Literal reading: swapped roles.
    job = prepare({"episodes": [str(bags)], "geometry_reading": "literal"})
    from dh_tracker_tuning.tune import tuned_parameters
    p = tuned_parameters(np.array(theta), job.base, "literal")["instrument"]
    assert p["lobe_radius_nm"] == theta[1] and p["scan_radius_nm"] == theta[3]


@pytest.mark.parametrize("extra, message", [
    (["--diffusion-um2-per-s", "2"], "--diffusion-um2-per-s 2 but the episodes have D = 1"),
    (["--rate-hz", "1000"], "--rate-hz 1000 but the episodes were recorded at 2000 Hz"),
    (["--executor", "dask"], "--executor 'dask' needs dask_scheduler_address"),
    (["--bounds-G", "100", "5"], r"--bounds-G \[100, 5\] is invalid; expected finite low < high"),
    (["--duration-s", "0.5"], r"training episodes last 0.1 s \(200 scans\) but a training "
                              r"episode of 0.5 s needs 1000 scans"),
    (["--validation-episodes", "BAGS"], r"validation episodes last 0.1 s .* t_val = 0.2 s"),
    (["--backend", "gpu"], "--backend 'gpu' is invalid"),
    (["--bounds-n-points", "3.2", "3.8"], r"--bounds-n-points \[3.2, 3.8\] holds no integer"),
])
def test_bad_options_are_refused_with_a_clear_message(bags, tmp_path, capsys, extra, message):
    extra = [str(bags) if e == "BAGS" else e for e in extra]
    argv = ["--episodes", str(bags), "--output-dir", str(tmp_path), *SMALL, *extra]
    if "--validation-episodes" in extra:
        argv += ["--t-val-s", "0.2"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("tune: ")
    import re
    assert re.search(message, err), err


def test_missing_episode_path_and_unknown_executor(tmp_path, capsys):
    assert main(["--episodes", str(tmp_path / "nope"), *SMALL]) == 2
    assert f"episodes: '{tmp_path / 'nope'}' does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["--episodes", str(tmp_path / "empty"), *SMALL]) == 2
    assert "holds no rosbag2 bag" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["--executor", "gpu"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'gpu'" in capsys.readouterr().err


def test_resume_wall_time_modes_and_the_no_resume_hint(bags, tmp_path, capsys):
    """wall_time_s counts every part of a resumed tuning; outputs are written with the
    umask's mode like the PNG (mkstemp made them 0600); a checkpoint of another problem
    names the command's --no-resume."""
    import os

    from dh_tracker_tuning.tune import WALL_TIME_FILE

    out = tmp_path / "tuning"
    argv = ["--episodes", str(bags), "--output-dir", str(out), *SMALL]
    old = os.umask(0o022)
    try:
        assert main(argv) == 0
    finally:
        os.umask(old)
    for name in ("tuned_params.yaml", "tuning_report.json", "tuning_history.png"):
        assert (out / name).stat().st_mode & 0o777 == 0o644, name
    first = json.loads((out / "tuning_report.json").read_text())["wall_time_s"]
    # a resume of the finished run: the report counts the first run's time too
    (out / "checkpoints" / WALL_TIME_FILE).write_text(json.dumps({"wall_time_s": 1000.0}))
    assert main(argv) == 0
    resumed = json.loads((out / "tuning_report.json").read_text())["wall_time_s"]
    assert first > 0 and 1000.0 < resumed < 1000.0 + 60
    capsys.readouterr()
    assert main([*argv, "--swarm-size", "6"]) == 2
    err = capsys.readouterr().err
    assert "written for another problem" in err and "--no-resume" in err, err
    assert "resume=False" not in err


def test_settings_from_the_tuner_params_file_checked_first(bags, tmp_path, capsys):
    """tune reads the tuner node's params file (config/tuner.yaml): a misspelled name or a
    YAML error is one line naming the file and line, before anything runs."""
    good = tmp_path / "tuner.yaml"
    good.write_text(yaml.safe_dump({"tuner": {"ros__parameters": {
        "episodes": [str(bags)], "output_dir": str(tmp_path / "out"), "swarm_size": 3}}}))
    from dh_tracker_tuning.tune import _parser, params_file_settings
    settings = params_file_settings([str(good)])
    assert settings["swarm_size"] == 3
    parser = _parser()
    parser.set_defaults(**settings)
    assert parser.parse_args(["--swarm-size", "5"]).swarm_size == 5   # the command line wins
    bad = tmp_path / "bad.yaml"
    bad.write_text("tuner:\n  ros__parameters:\n    swarm_sise: 8\n")
    assert main(["--params-file", str(bad), *SMALL]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and f"'swarm_sise' ({bad}:3); did you mean swarm_size?" in err[0]
    bad.write_text("tuner:\n  ros__parameters:\n    swarm_size: [8\n")
    assert main(["--params-file", str(bad), *SMALL]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"tune: invalid params file: {bad}:4"), err

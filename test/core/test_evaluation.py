"""The evaluation package: interval and histogram helpers, CRB, trajectories, the pipeline
end to end (files, resume), and the evaluate command's bad options."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.special import erfc

from dh_tracker_tuning.evaluation import cli
from dh_tracker_tuning.evaluation import pipeline as pl
from dh_tracker_tuning.evaluation.crb import loop_mean_time_s, loss_probability, scan_crb_nm
from dh_tracker_tuning.evaluation.stats import (
    histogram_edges,
    mean_interval,
    summarize_times,
    wilson_interval,
)
from dh_tracker_tuning.evaluation.trajectories import confined, drift, load_trajectories

# --------------------------------------------------------------------------- stats


def test_mean_interval_covers_at_its_nominal_rate():
    """2000 samples of n = 30 from N(3, 2^2): the 95 % interval covers 3 in 95 % of them,
    within 3 binomial standard deviations (0.015)."""
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(2000):
        _, lo, hi = mean_interval(rng.normal(3.0, 2.0, 30))
        hits += lo <= 3.0 <= hi
    assert abs(hits / 2000 - 0.95) < 3 * math.sqrt(0.95 * 0.05 / 2000)


def test_wilson_interval_covers_a_binomial_proportion():
    rng = np.random.default_rng(8)
    p, n, reps = 0.8, 100, 2000
    hits = sum(lo <= p <= hi for lo, hi in
               (wilson_interval(int(k), n) for k in rng.binomial(n, p, reps)))
    assert abs(hits / reps - 0.95) < 3 * math.sqrt(0.95 * 0.05 / reps) + 0.01


def test_histogram_in_the_papers_bins():
    edges = histogram_edges(0.2, 30.0)
    np.testing.assert_allclose(edges, [0, 0.2, 5, 10, 15, 20, 25, 30])
    times = np.array([0.1, 0.19, 0.3, 4.9, 5.0, 12.0, 29.9, 30.0, 30.0])
    s = summarize_times(times, 30.0, 0.2)
    assert s.counts == (2, 2, 1, 1, 0, 0, 3)
    assert s.full_fraction == pytest.approx(2 / 9)
    assert s.median_s == 5.0
    with pytest.raises(ValueError, match="tau_s"):
        histogram_edges(0.0)


def test_exponential_times_summary_matches_the_distribution():
    """Exponential(mean 2 s) capped at 30 s: the interval holds the true mean 2 s."""
    t = np.random.default_rng(9).exponential(2.0, 4000)
    s = summarize_times(t, 30.0, 0.1)
    assert s.mean_low_s < 2.0 < s.mean_high_s
    assert s.median_s == pytest.approx(2.0 * math.log(2), rel=0.06)
    # [0, 0.1) holds 1 - exp(-0.05) of the runs, within 4 binomial std
    p0 = 1 - math.exp(-0.05)
    assert abs(s.counts[0] / 4000 - p0) < 4 * math.sqrt(p0 * (1 - p0) / 4000)

# --------------------------------------------------------------------------- CRB


@pytest.mark.parametrize("sigma", [80.0, 100.0, 150.0])
def test_loss_probability_is_maxwells_tail_for_isotropic_errors(sigma):
    x = 500.0 / sigma
    exact = erfc(x / math.sqrt(2)) + math.sqrt(2 / math.pi) * x * math.exp(-x * x / 2)
    assert loss_probability(np.eye(3) * sigma**2) == pytest.approx(exact, rel=1e-3)


def test_loop_time_falls_with_d_and_crb_is_positive():
    crb, cov = scan_crb_nm([22.565, 1200.0, 15, 971.9, 62.19])
    assert np.all(crb > 10) and np.all(crb < 200)
    times = [loop_mean_time_s(cov, d) for d in (1, 5, 10)]
    assert times[0] == pytest.approx(30.0, rel=1e-3) and times[0] > times[1] > times[2]
    assert loop_mean_time_s(np.zeros((3, 3)), 10) > times[2]

# --------------------------------------------------------------------------- trajectories


def test_confined_stationary_spread_and_drift_slope():
    seeds = np.arange(200)
    c = confined(seeds, 4000, 5.0, 5e-4, trap_radius_nm=200.0)
    assert np.std(c[:, -1, :]) == pytest.approx(200.0, rel=0.08)
    d = drift(seeds[:50], 2000, 0.0, 5e-4, (1000.0, -2000.0, 0.0))
    np.testing.assert_allclose(d[0, -1], [1000.0 * 1999 * 5e-4, -2000.0 * 1999 * 5e-4, 0.0])


def test_load_trajectories_npy_and_csv(tmp_path):
    data = np.random.default_rng(3).normal(size=(2, 5, 3)) * 100 + 50
    np.save(tmp_path / "t.npy", data)
    got = load_trajectories(tmp_path / "t.npy")
    np.testing.assert_allclose(got, data - data[:, :1])
    with (tmp_path / "t.csv").open("w") as f:
        f.write("traj,x_nm,y_nm,z_nm\n")
        for i in range(2):
            for k in range(5):
                x, y, z = (float(v) for v in data[i, k])
                f.write(f"{i},{x!r},{y!r},{z!r}\n")
    np.testing.assert_allclose(load_trajectories(tmp_path / "t.csv"), got)
    with pytest.raises(ValueError, match="has 5 scans; expected at least 10"):
        load_trajectories(tmp_path / "t.npy", n_scans=10)

# --------------------------------------------------------------------------- pipeline

TINY = pl.Budget("tiny", 4, 2, 3, 0.25, 4, 0, False, 1)


@pytest.fixture()
def tiny(monkeypatch):
    monkeypatch.setitem(pl.BUDGETS, "tiny", TINY)


def _options(out, **kw):
    base = dict(out=str(out), diffusions=(1.0, 4.0), n_trajectories=6, t_max_s=0.5,
                budget="tiny")
    base.update(kw)
    return pl.EvaluateOptions(**base)


@pytest.mark.slow
def test_pipeline_end_to_end_writes_everything_and_resumes_identically(tmp_path, tiny):
    full = _options(tmp_path / "full")
    rows = pl.run_evaluation(full)
    assert [(r["estimator"], r["D"]) for r in rows] == [
        ("halves", 1.0), ("ml", 1.0), ("halves", 4.0), ("ml", 4.0)]
    figs = cli.make_figures(full.out, rows, full)
    for name in ("results.json", "results.csv", "fig5_halves.png", "fig5_ml.png",
                 "fig5_compare.png", "fig4.png"):
        assert (tmp_path / "full" / name).stat().st_size > 0, name
    assert len(figs) == 4
    data = json.loads((tmp_path / "full" / "results.json").read_text())
    assert data["format"] == pl.RESULTS_FORMAT and len(data["results"]) == 4
    r = data["results"][1]
    assert r["budget_match"] is not None
    assert sum(r["hist_counts"]) == 6 and len(r["tracking_time_s"]) == 6
    assert len((tmp_path / "full" / "results.csv").read_text().splitlines()) == 5

    # Interrupted after the second (estimator, D) pair, then resumed.
    part = _options(tmp_path / "part")

    class StopError(Exception):
        pass

    seen = []

    def stop_after_two(row):
        seen.append(row)
        if len(seen) == 2:
            raise StopError

    with pytest.raises(StopError):
        pl.run_evaluation(part, on_row=stop_after_two)
    assert len(list((tmp_path / "part" / "checkpoints").glob("*_d*.json"))) == 2
    resumed = pl.run_evaluation(part)

    def strip(rs):
        return [{k: v for k, v in x.items() if k != "seconds"} for x in rs]

    assert json.dumps(strip(resumed)) == json.dumps(strip(rows))


def test_params_file_skips_tuning(tmp_path, tiny):
    params = tmp_path / "theta.json"
    params.write_text(json.dumps({"halves": {"1": [22.565, 1200, 15, 971.9, 62.19]}}))
    rows = pl.run_evaluation(_options(tmp_path / "o", diffusions=(1.0,), estimators=("halves",),
                                      params_file=str(params)))
    assert rows[0]["tuning"]["source"] == "params_file"
    assert rows[0]["theta"] == [22.565, 1200, 15, 971.9, 62.19]


def test_resume_notices_a_params_file_edited_in_place(tmp_path, tiny):
    params = tmp_path / "theta.json"
    first = [22.565, 1200, 15, 971.9, 62.19]
    params.write_text(json.dumps({"halves": {"1": first}, "ml": {"1": first}}))
    opts = _options(tmp_path / "o", diffusions=(1.0,), params_file=str(params))
    rows = pl.run_evaluation(opts)
    again = pl.run_evaluation(opts)                              # unchanged: from checkpoints
    assert [r["seconds"] for r in again] == [r["seconds"] for r in rows]
    second = [60.0, 1000, 16, 800.0, 150.0]
    params.write_text(json.dumps({"halves": {"1": second}, "ml": {"1": first}}))
    edited = pl.run_evaluation(opts)
    assert edited[0]["theta"] == second and edited[0]["seconds"] != rows[0]["seconds"]
    # the ML row is matched to the paper estimator's new C-bar, so it is redone too
    assert edited[1]["budget_match"]["target_counts"] == edited[0]["mean_counts_per_scan"]
    assert edited[1]["budget_match"]["target_counts"] != rows[1]["budget_match"]["target_counts"]


def test_max_iter_caps_the_budgets_pso_and_is_recorded(tmp_path, tiny):
    opts = _options(tmp_path / "o", diffusions=(1.0,), estimators=("halves",), max_iter=1)
    rows = pl.run_evaluation(opts)
    attempts = rows[0]["tuning"]["attempts"]
    assert [a["pso_iterations"] for a in attempts] == [1]           # the budget's cap is 2
    assert "Maximum number of iterations" in attempts[0]["pso_stop"]
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert data["budget"]["max_iter"] == 1 and data["options"]["max_iter"] == 1
    assert opts.key() != _options(tmp_path / "o", diffusions=(1.0,)).key()


@pytest.mark.parametrize("argv, message", [
    (["--max-iter", "-1"], "max_iter = -1 is invalid; expected an integer >= 1, or 0"),
    (["--diffusions", ""], "diffusions = [] is empty; expected at least one D"),
    (["--n-trajectories", "0"], "n_trajectories = 0 is invalid; expected an integer >= 2"),
    (["--budget", "huge"], "budget = 'huge' is invalid"),
    (["--estimators", "kalman"], "estimators = ['kalman'] is invalid"),
])
def test_bad_options_give_one_line(tmp_path, capsys, argv, message):
    assert cli.main(["--out", str(tmp_path), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]


def test_d_without_recorded_episodes_gives_one_line(tmp_path, capsys, tiny):
    from dh_tracker_tuning.episode_bags import write_library
    write_library(tmp_path / "eps", [0, 1, 2], [1.0], 0.25, reference_run=False)
    code = cli.main(["--out", str(tmp_path / "o"), "--no-progress", "--budget", "tiny",
                     "--episodes", str(tmp_path / "eps"), "--diffusions", "2",
                     "--n-trajectories", "4", "--t-max-s", "0.5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "D = 2 um^2/s but the episodes in" in err[-1]
    assert "d_1um2_per_s" in err[-1] and "Traceback" not in err[-1]


@pytest.mark.parametrize("content, message", [
    ("{not json", "is not valid JSON"),
    ("[1, 2]", "holds a JSON list; expected an object"),
    ('{"halves": {"1": [22.5, 1200]}}', "is malformed (ValueError: Theta at D = 1 has shape (2,)"),
    ('{"halves": {"one": [1, 2, 3, 4, 5]}}', "is malformed (ValueError"),
    ('{"format": "dh_tracker.evaluation", "results": [{"D": 1}]}', "is malformed (KeyError"),
])
def test_malformed_params_file_gives_one_line(tmp_path, capsys, content, message):
    params = tmp_path / "theta.json"
    params.write_text(content)
    code = cli.main(["--out", str(tmp_path / "o"), "--no-progress", "--estimators", "halves",
                     "--diffusions", "1", "--params-file", str(params)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert f"params_file = {str(params)!r}" in err[0] and message in err[0]


def test_report_prints_the_tables_and_refuses_bad_files(tmp_path, capsys):
    from dh_tracker_tuning.evaluation import report
    row = {"estimator": "halves", "D": 9.0, "theta": [96.51, 1200, 16, 994.5, 220], "n": 2,
           "mean_T_s": 0.216, "mean_T_low_s": 0.197, "mean_T_high_s": 0.234,
           "median_T_s": 0.146, "std_T_s": 0.21, "full_fraction": 0.0,
           "hist_counts": [1, 1, 0, 0, 0, 0, 0], "tau_s": 0.0183,
           "mean_counts_per_scan": 149.2, "signal_kcps_per_lobe": 133.2, "E_xy_nm": 128.1,
           "E_xyz_nm": 193.7, "mae_x_nm": 79.8, "mae_y_nm": 83.3, "mae_z_nm": 124.6,
           "crb_nm": [17.9, 19.4, 19.5], "crb_loop_mean_T_s": 24.65,
           "brownian_floor_mean_T_s": 26.64,
           "seconds": {"tune": 267.2, "match": 0.0, "evaluate": 11.0}}
    good = tmp_path / "results.json"
    good.write_text(json.dumps({"format": pl.RESULTS_FORMAT, "results": [row]}))
    assert report.main([str(good)]) == 0
    out = capsys.readouterr().out
    assert "| 9 | 0.216 [0.197, 0.234] | – |" in out                  # comparison, no ml row
    assert "| halves | 9 | 267.2 | 0.0 | 11.0 |" in out
    assert report.main([str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.json" in err[0] and "cannot be read" in err[0]
    bad = tmp_path / "bad.json"
    bad.write_text('{"results": [{"D": 1}]}')
    assert report.main([str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not an evaluate results.json" in err[0]


# --------------------------------------------------------------------------- model mismatch

def _theta_file(tmp_path, d=5.0):
    from dh_tracker_tuning.evaluation import figures
    path = tmp_path / "theta.json"
    path.write_text(json.dumps({"halves": {f"{d:g}": list(figures.PAPER_THETA)},
                                "ml": {f"{d:g}": list(figures.PAPER_THETA)}}))
    return path


def test_mismatch_study_rows_files_and_shared_calibrated_point(tmp_path):
    from dh_tracker_tuning.evaluation import mismatch
    params = _theta_file(tmp_path)
    rows = mismatch.run_mismatch(str(params), (5.0,), ("lobe_radius", "diffusion"),
                                 n_trajectories=4, t_max_s=0.5)
    factors = [(r["quantity"], r["factor"]) for r in rows]
    assert factors == [("lobe_radius", f) for f in mismatch.QUANTITIES["lobe_radius"][2]] + \
        [("diffusion", f) for f in mismatch.QUANTITIES["diffusion"][2]]
    one = [r for r in rows if r["factor"] == 1.0]
    assert one[0]["tracking_time_s"] == one[1]["tracking_time_s"]      # evaluated once
    # the factor reaches the filter: a 20 % wrong lobe distance changes the runs
    by_f = {r["factor"]: r for r in rows if r["quantity"] == "lobe_radius"}
    assert by_f[1.2]["tracking_time_s"] != by_f[1.0]["tracking_time_s"] or \
        by_f[1.2]["E_xyz_nm"] != by_f[1.0]["E_xyz_nm"]
    paths = mismatch.write_tables(tmp_path / "out", rows, str(params))
    fig = mismatch.mismatch_figure(rows, {}, tmp_path / "out" / "mismatch.png")
    for p in [*paths, fig]:
        assert p.stat().st_size > 0
    assert len((tmp_path / "out" / "mismatch.csv").read_text().splitlines()) == len(rows) + 1


@pytest.mark.parametrize("argv, message", [
    (["--quantities", "gain"], "quantities = ['gain'] is invalid"),
    (["--diffusions", "3"], "has no Theta for estimator 'ml' at D = 3"),
])
def test_mismatch_bad_options_give_one_line(tmp_path, capsys, argv, message):
    from dh_tracker_tuning.evaluation import mismatch
    code = mismatch.main(["--params-file", str(_theta_file(tmp_path)), "--diffusions", "5",
                          "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0]


def test_evaluate_ml_model_scale_option_is_checked(tmp_path, capsys):
    assert cli.main(["--out", str(tmp_path), "--no-progress", "--ml-model-scale", "1,1"]) == 2
    assert "ml_model_scale = [1.0, 1.0] is invalid; expected 6 factors" in capsys.readouterr().err
    assert cli.main(["--out", str(tmp_path), "--no-progress",
                     "--ml-model-scale", "1,1,0,1,1,1"]) == 2
    assert "ml_model_scale.sigma = 0.0 is out of range" in capsys.readouterr().err


def test_figure_titles_name_where_theta_came_from():
    assert cli._theta_source(pl.EvaluateOptions(params_file="runs/combined.json")) == \
        "Θ from combined.json"
    assert cli._theta_source(pl.EvaluateOptions(budget="paper", max_iter=30)) == \
        "budget 'paper', ≤ 30 PSO iterations"
    assert cli._theta_source(pl.EvaluateOptions(budget="medium")) == "budget 'medium'"


def test_start_params_file_seeds_the_first_swarm(tmp_path, tiny, monkeypatch):
    """``--start-params-file``: the tuning runs, from a base whose Theta is the given one
    (Algorithm 1 puts the base's Theta into its first swarm); the row records the start."""
    from dh_tracker_tuning.core.evaluator import config_to_theta

    start = [30.0, 1100.0, 18.0, 900.0, 80.0]
    params = tmp_path / "start.json"
    params.write_text(json.dumps({"halves": {"1": start}}))
    bases = []

    def spy(base, *args, **kwargs):
        bases.append(config_to_theta(base))
        return real_tune(base, *args, **kwargs)

    real_tune = pl.tune
    monkeypatch.setattr(pl, "tune", spy)
    options = _options(tmp_path / "o", diffusions=(1.0,), estimators=("halves",),
                       start_params_file=str(params))
    options.check()
    rows = pl.run_evaluation(options)
    assert len(bases) == 1 and np.allclose(bases[0], start)
    assert rows[0]["tuning"]["source"] == "tune" and rows[0]["tuning"]["start"] == start
    # a different start is a different result (its own checkpoint key)
    assert options.key() != _options(tmp_path / "o", diffusions=(1.0,),
                                     estimators=("halves",)).key()


@pytest.mark.parametrize("extra, message", [
    (["--start-params-file", "missing.json"], "start_params_file = 'missing.json' does not exist"),
    (["--start-params-file", "START", "--params-file", "START"], "expected one: a start"),
])
def test_bad_start_params_file_gives_one_line(tmp_path, capsys, monkeypatch, extra, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "START").write_text(json.dumps({"halves": {"1": [22.5, 1200, 15, 970, 62]}}))
    code = cli.main(["--out", "o", "--no-progress", "--estimators", "halves",
                     "--diffusions", "1", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err

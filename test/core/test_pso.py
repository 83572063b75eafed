"""Particle swarm optimisation, local refinement and the robust tuning loop (Algorithm 1)."""

import dataclasses
import json

import numpy as np
import pytest

from dh_tracker_sim.core import ConfigError, MotionConfig
from dh_tracker_tuning.core import EpisodeConfig
from dh_tracker_tuning.core.algorithm1 import PAPER_BOUNDS, TuneConfig, objective_j, tune
from dh_tracker_tuning.core.pso import minimize_pso, stalled
from dh_tracker_tuning.core.refine import refine


def sphere(x, centre=0.3):
    return np.sum((x - centre) ** 2, axis=1)


def rosenbrock(x):
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_optimum_inside_the_bounds(dim):
    res = minimize_pso(sphere, [(-2.0, 3.0)] * dim, rng=1, swarm_size=32, max_iter=300,
                       velocity_tol=1e-7)
    np.testing.assert_allclose(res.x, 0.3, atol=1e-5)
    assert res.fun < 1e-9
    assert res.success and "collapsed" in res.message and res.nit < 300
    assert res.nfev == res.nit * 32
    assert res.history.shape == (res.nit,) and np.all(np.diff(res.history) <= 0)
    assert res.history[-1] == res.fun


@pytest.mark.parametrize(("dim", "atol"), [(2, 1e-3), (3, 5e-2)])
def test_rosenbrock(dim, atol):
    res = minimize_pso(rosenbrock, [(-2.0, 3.0)] * dim, rng=2, swarm_size=64, max_iter=400,
                       velocity_tol=1e-9)
    np.testing.assert_allclose(res.x, 1.0, atol=atol)
    assert res.fun < 1e-2


def test_optimum_at_a_bound():
    target = np.array([-5.0, 2.0, 7.0])       # outside in x0 and x2: the box corner is best
    res = minimize_pso(lambda x: np.sum((x - target) ** 2, axis=1),
                       [(-1.0, 1.0), (0.0, 5.0), (0.0, 4.0)], rng=3, swarm_size=24)
    np.testing.assert_allclose(res.x, [-1.0, 2.0, 4.0], atol=1e-6)
    assert res.x[0] == -1.0 and res.x[2] == 4.0      # exactly on the bound (clipped)


def test_integer_dimensions_are_evaluated_and_returned_integral():
    seen = []

    def func(x):
        seen.append(x[:, 0].copy())
        return (x[:, 0] - 2.6) ** 2 + (x[:, 1] - 0.3) ** 2

    res = minimize_pso(func, [(0.2, 9.7), (0.0, 1.0)], integrality=[True, False], rng=4,
                       swarm_size=16, max_iter=100)
    values = np.concatenate(seen)
    assert np.all(values == np.round(values)) and values.min() >= 1 and values.max() <= 9
    assert res.x[0] == 3.0 and abs(res.x[1] - 0.3) < 1e-4


def test_same_seed_same_run_and_no_global_random_state():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = minimize_pso(rosenbrock, [(-2.0, 2.0)] * 2, rng=5, swarm_size=10, max_iter=20)
    b = minimize_pso(rosenbrock, [(-2.0, 2.0)] * 2, rng=np.random.default_rng(5),
                     swarm_size=10, max_iter=20)
    c = minimize_pso(rosenbrock, [(-2.0, 2.0)] * 2, rng=6, swarm_size=10, max_iter=20)
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.history, b.history)
    assert not np.array_equal(a.history, c.history)
    assert a.nit == 20 and not a.success and "Maximum number of iterations" in a.message


class InterruptError(Exception):
    pass


def test_stall_rule_matches_matlab_particleswarm():
    # |f[k-S] - f[k]| / max(1, |f[k]|) < tol, only once more than S iterations have run
    assert not stalled([5.0] * 3, 3, 1e-6)                 # S iterations: not yet
    assert stalled([5.0] * 4, 3, 1e-6)
    assert not stalled([5.0, 4.0, 4.0, 4.0], 3, 1e-6)      # improved inside the window
    assert stalled([5.0, 4.0, 4.0, 4.0, 4.0], 3, 1e-6)
    # below 1 in magnitude the change is absolute, above it relative
    assert stalled([1e-7, 1e-7, 0.0], 2, 1e-6) and not stalled([3e-6, 0.0, 0.0], 2, 1e-6)
    assert stalled([1e6 + 0.5, 1e6, 1e6], 2, 1e-6) and not stalled([1e6 + 2, 1e6, 1e6], 2, 1e-6)
    assert not stalled([np.inf, np.inf, np.inf], 1, 1e-6)  # nothing finite found yet
    assert not stalled([5.0] * 50, 0, 1e-6)                # 0: off


def test_stall_stop_ends_a_converged_swarm_and_only_then():
    # a flat objective: the best value never changes, so the run stops after S + 1 iterations
    flat = minimize_pso(lambda x: np.ones(len(x)), [(0.0, 1.0)] * 2, rng=3, swarm_size=6,
                        max_iter=100, velocity_tol=0.0, stall_iterations=5)
    assert flat.nit == 6 and flat.success and "stalled" in flat.message
    # a strictly improving objective never stalls: f = -iteration count
    calls = {"n": 0}

    def improving(x):
        calls["n"] += 1
        return np.full(len(x), -float(calls["n"]))

    res = minimize_pso(improving, [(0.0, 1.0)] * 2, rng=3, swarm_size=6, max_iter=30,
                       velocity_tol=0.0, stall_iterations=5)
    assert res.nit == 30 and not res.success
    # the sphere stops by stalling before the cap and still finds its optimum
    sph = minimize_pso(sphere, [(-2.0, 3.0)] * 2, rng=1, swarm_size=32, max_iter=1000,
                       velocity_tol=0.0, stall_iterations=20, function_tolerance=1e-12)
    assert sph.success and "stalled" in sph.message and sph.nit < 1000
    np.testing.assert_allclose(sph.x, 0.3, atol=1e-5)


def test_stall_stop_resumes_to_the_identical_result(tmp_path):
    path = tmp_path / "swarm.json"
    kwargs = dict(swarm_size=8, max_iter=500, velocity_tol=0.0, stall_iterations=10,
                  function_tolerance=1e-9)
    full = minimize_pso(rosenbrock, [(-2.0, 2.0)] * 2, rng=11, **kwargs)
    assert full.success and full.nit < 500

    def stop_early(info):
        if info.nit == full.nit - 3:
            raise InterruptError

    with pytest.raises(InterruptError):
        minimize_pso(rosenbrock, [(-2.0, 2.0)] * 2, rng=11, callback=stop_early,
                     checkpoint=path, **kwargs)
    resumed = minimize_pso(rosenbrock, [(-2.0, 2.0)] * 2, rng=11, checkpoint=path, **kwargs)
    assert resumed.nit == full.nit and resumed.message == full.message
    np.testing.assert_array_equal(resumed.history, full.history)


def test_checkpoint_resume_gives_the_identical_result(tmp_path):
    path = tmp_path / "swarm.json"
    kwargs = dict(integrality=[False, True, False], swarm_size=12, max_iter=15,
                  velocity_tol=0.0)
    bounds = [(-2.0, 2.0), (0.0, 6.0), (-1.0, 3.0)]

    def func(x):
        return rosenbrock(x[:, [0, 2]]) + (x[:, 1] - 2.0) ** 2

    full = minimize_pso(func, bounds, rng=7, **kwargs)

    def stop_after_3(info):
        if info.nit == 3:
            raise InterruptError

    with pytest.raises(InterruptError):
        minimize_pso(func, bounds, rng=7, callback=stop_after_3, checkpoint=path, **kwargs)
    saved = json.loads(path.read_text())
    assert saved["nit"] == 3 and len(saved["history"]) == 3
    assert not list(tmp_path.glob("*.tmp"))          # written atomically, no leftovers
    # rng=99 is ignored: the state, generator included, comes from the checkpoint.
    resumed = minimize_pso(func, bounds, rng=99, checkpoint=path, **kwargs)
    assert resumed.resumed_at == 3
    np.testing.assert_array_equal(resumed.x, full.x)
    assert resumed.fun == full.fun and resumed.nit == full.nit and resumed.nfev == full.nfev
    np.testing.assert_array_equal(resumed.history, full.history)
    # The best position per iteration survives the checkpoint too (the tuner's Theta history).
    np.testing.assert_array_equal(resumed.x_history, full.x_history)
    assert full.x_history.shape == (full.nit, 3)
    np.testing.assert_array_equal(full.x_history[-1], full.x)
    assert np.all(func(full.x_history) == full.history)
    # A finished checkpoint returns at once; one of another problem is refused.
    again = minimize_pso(lambda x: pytest.fail("evaluated"), bounds, checkpoint=path, **kwargs)
    np.testing.assert_array_equal(again.x, full.x)
    with pytest.raises(ValueError, match="swarm_size = 12 there, 13 here"):
        minimize_pso(func, bounds, checkpoint=path, **{**kwargs, "swarm_size": 13})
    with pytest.raises(ValueError, match="checkpoint_key = None there, 'other' here"):
        minimize_pso(func, bounds, checkpoint=path, checkpoint_key="other", **kwargs)
    fresh = minimize_pso(func, bounds, rng=8, checkpoint=path, resume=False, **kwargs)
    assert fresh.resumed_at == 0


def test_callback_can_stop_the_run():
    res = minimize_pso(sphere, [(-1.0, 1.0)] * 2, rng=0, swarm_size=4,
                       callback=lambda info: info.nit >= 2)
    assert res.nit == 2 and not res.success and "callback" in res.message


@pytest.mark.parametrize(("bounds", "kwargs", "match"), [
    ([(1.0, 1.0)], {}, r"bounds\[0\] = \(1.0, 1.0\) is empty; expected low < high"),
    ([(0.0, 1.0), (3.0, -2.0)], {}, r"bounds\[1\] = \(3.0, -2.0\) is empty"),
    ([(0.0, np.nan)], {}, r"bounds\[0\] = \(0.0, nan\) is not finite"),
    ([0.0, 1.0], {}, r"bounds has shape \(2,\); expected .* \(D, 2\)"),
    ([(0.0, 1.0, 2.0)], {}, r"bounds has shape \(1, 3\)"),
    ([(0.2, 0.8)], {"integrality": [True]}, r"bounds\[0\] = \(0.2, 0.8\) holds no integer"),
    ([(0.0, 1.0)], {"integrality": [True, False]}, r"integrality has shape \(2,\)"),
    ([(0.0, 1.0)], {"swarm_size": 1}, r"swarm_size = 1 is too small; expected an integer >= 2"),
    ([(0.0, 1.0)], {"max_iter": 0}, r"max_iter = 0 is too small; expected an integer >= 1"),
    ([(0.0, 1.0)], {"swarm_size": 2.5}, r"swarm_size = 2.5 is not an integer"),
    ([(0.0, 1.0)], {"velocity_tol": -1.0}, r"velocity_tol = -1.0 is out of range"),
    ([(0.0, 1.0)], {"stall_iterations": -1}, r"stall_iterations = -1 is too small"),
    ([(0.0, 1.0)], {"function_tolerance": -1e-6}, r"function_tolerance = -1e-06 is out of"),
    ([(0.0, 1.0)], {"rng": "seed"}, r"rng = 'seed' is invalid"),
    ([(0.0, 1.0)], {"x0": [[2.0]]}, r"x0 = \[\[2.0\]\] is not inside the bounds"),
])
def test_bad_arguments_are_refused(bounds, kwargs, match):
    with pytest.raises(ValueError, match=match):
        minimize_pso(sphere, bounds, **kwargs)


def test_bad_objective_output_is_refused():
    with pytest.raises(ValueError, match=r"func returned shape \(3,\); expected \(4,\)"):
        minimize_pso(lambda x: np.zeros(3), [(0.0, 1.0)], swarm_size=4)


def test_non_finite_values_never_win():
    res = minimize_pso(lambda x: np.where(x[:, 0] > 0.5, np.nan, (x[:, 0] - 0.7) ** 2),
                       [(0.0, 1.0)], rng=1, swarm_size=8, max_iter=60)
    assert np.isfinite(res.fun) and res.x[0] <= 0.5 and abs(res.x[0] - 0.5) < 1e-3


@pytest.mark.parametrize("method", ["Powell", "L-BFGS-B"])
def test_refine_moves_the_continuous_dimensions_only(method):
    def f(x):
        return (x[0] - 0.25) ** 2 + (x[1] - 3.0) ** 2 + 1e-4 * (x[2] - 50.0) ** 2

    res = refine(f, [0.9, 5.0, 10.0], [(0.0, 1.0), (0.0, 10.0), (0.0, 100.0)],
                 [False, True, False], method=method)
    assert res.improved and res.fun < res.fun0
    assert res.x[1] == 5.0                      # integer dimension held
    np.testing.assert_allclose(res.x[[0, 2]], [0.25, 50.0], atol=0.05 if method == "Powell"
                               else 1.0)


def test_refine_never_returns_a_worse_point():
    res = refine(lambda x: 0.0 if x[0] == 0.5 else 1.0, [0.5], [(0.0, 1.0)], maxfev=10)
    assert res.fun == 0.0 and res.x[0] == 0.5 and not res.improved


def test_objective_j():
    t = np.array([[1.0, 2.0, 3.0], [2.0, 2.0, 2.0]])
    c = np.array([[10.0, np.nan, 30.0], [np.nan, np.nan, np.nan]])
    j = objective_j(t, c, alpha=0.1, lambda_std=0.5, ddof=1)
    np.testing.assert_allclose(j, [2.0 - 0.1 * 20.0 - 0.5 * 1.0, 2.0])


def test_tune_config_validation():
    assert TuneConfig().bounds == PAPER_BOUNDS
    assert TuneConfig().validation_time_s(7.0) == 9.0
    assert TuneConfig().validation_time_s(8.0) == 1.0
    assert TuneConfig(t_val_s=2.5).validation_time_s(8.0) == 2.5
    with pytest.raises(ConfigError, match=r"rho_star = 1\.5 is out of range"):
        TuneConfig(rho_star=1.5)
    with pytest.raises(ConfigError, match="overlap the training seeds"):
        TuneConfig(val_seed_start=10)
    with pytest.raises(ConfigError, match=r"bounds\[1\] = \(1200.0, 700.0\) is empty"):
        TuneConfig(bounds=((5, 100), (1200, 700), (15, 70), (700, 1200), (10, 220)))
    with pytest.raises(ConfigError, match="n_train_episodes = 1 is out of range"):
        TuneConfig(n_train_episodes=1)
    with pytest.raises(ConfigError, match="geometry_reading = 'x'"):
        TuneConfig(geometry_reading="x")


@pytest.mark.slow
def test_tiny_tuning_run_improves_j(tmp_path):
    base = EpisodeConfig(duration_s=0.2, motion=MotionConfig(diffusion_um2_per_s=1.0))
    cfg = TuneConfig(swarm_size=6, max_iter=3, n_train_episodes=3, n_val_episodes=4,
                     t_val_s=0.1, max_restarts=0, refine_maxfev=25, pso_seed=0,
                     backend="numpy")
    res = tune(base, cfg, checkpoint_dir=tmp_path)
    (attempt,) = res.attempts
    initial_best = attempt.j_history[0]
    assert res.j > initial_best
    assert np.all(np.diff(attempt.j_history) >= 0) and res.j >= attempt.j_history[-1]
    low, high = np.array(PAPER_BOUNDS).T
    assert np.all(res.theta >= low) and np.all(res.theta <= high)
    assert res.theta[2] == round(res.theta[2])
    assert 0.0 <= res.rho <= 1.0 and res.success == (res.rho >= 0.9)
    assert 0.0 < res.mean_tracking_time_s <= 0.1 + base.scan.period_s
    assert res.mae_nm.shape == (3,) and res.mean_counts_per_scan > 0
    assert set(res.theta_named) == {"G", "R_nm", "n_points", "r_scan_nm", "k3_nm_per_rad"}
    assert (tmp_path / "pso_attempt0.json").exists()
    # Resuming from the finished checkpoint reproduces the tuning.
    again = tune(base, cfg, checkpoint_dir=tmp_path)
    np.testing.assert_array_equal(again.theta, res.theta)
    assert again.j == res.j and again.rho == res.rho
    # Checkpoints of another objective are refused.
    with pytest.raises(ValueError, match="checkpoint_key"):
        tune(base, dataclasses.replace(cfg, alpha=0.02), checkpoint_dir=tmp_path)

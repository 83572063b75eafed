"""The fused numba kernel of the batch evaluator against the numpy loop and run_episodes.

Every comparison is bit for bit: the kernel's only deviation from the numpy arithmetic is
the C library's exp/sin/cos/hypot, which reach the results only through a photon count, and
a count flips with probability ~1e-16 per sample (kernels module docstring); over the
~1e7 samples of this file that is ~1e-9.
"""

import dataclasses

import numpy as np
import pytest

from dh_tracker_control.core import ControllerConfig
from dh_tracker_sim.core import MotionConfig, PsfConfig, StageConfig
from dh_tracker_sim.core.physics import brownian_trajectory_nm
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core import evaluator as evaluator_module
from dh_tracker_tuning.core.evaluator import evaluate_batch, theta_to_config

pytest.importorskip("numba")
from dh_tracker_tuning.core import kernels  # needs numba

# Mixed n (15..70), tracked and quickly lost rows.
THETAS = np.array([
    [22.565, 1200.0, 15, 971.9, 62.19],
    [50.0, 900.0, 30, 1100.0, 150.0],
    [10.0, 1200.0, 70, 700.0, 20.0],
    [90.0, 700.0, 16, 1200.0, 200.0],
    [30.0, 1000.0, 41, 800.0, 100.0],
    [60.0, 1150.0, 23, 950.0, 40.0],
    [15.0, 1100.0, 52, 1000.0, 120.0],
])


def assert_same(a, b):
    """Identical metrics (dtype, NaN positions, values) and work accounting."""
    for f in dataclasses.fields(a.metrics):
        x, y = getattr(a.metrics, f.name), getattr(b.metrics, f.name)
        assert x.dtype == y.dtype, f.name
        np.testing.assert_array_equal(x, y, err_msg=f.name, strict=True)
    assert (a.scans_run, a.scan_steps, a.photon_samples) == \
        (b.scans_run, b.scan_steps, b.photon_samples)


def assert_rows_equal_reference(ev, thetas, base, seeds, reading="swapped", traj=None):
    e = len(seeds)
    for p, theta in enumerate(thetas):
        ref = run_episodes(theta_to_config(theta, base, reading), seeds,
                           trajectories_nm=traj).metrics
        for f in dataclasses.fields(ref):
            np.testing.assert_array_equal(getattr(ev.metrics, f.name)[p * e:(p + 1) * e],
                                          getattr(ref, f.name), err_msg=f.name, strict=True)


CASES = {
    # Different P and E, both readings, several motions.
    "mixed_swapped": (EpisodeConfig(duration_s=0.3, motion=MotionConfig(3.0)), THETAS,
                      [0, 7, 11, 12], "swapped"),
    "mixed_literal": (EpisodeConfig(duration_s=0.3, motion=MotionConfig(1.0)), THETAS[:4],
                      [4, 5], "literal"),
    # A first-order lag in x, y and z, other PSF values and gains.
    "lagged": (EpisodeConfig(
        duration_s=0.25, psf=PsfConfig(rotation_rad_per_nm=0.002, background_counts=2.0),
        stage=StageConfig(bandwidth_xy_hz=3000.0, bandwidth_z_hz=800.0),
        controller=ControllerConfig(k1_nm_per_count=1.5, k2_nm_per_count=2.5),
        motion=MotionConfig(2.0)), THETAS[:3], [3, 5, 8], "swapped"),
    # Lag in xy only: the stage takes the lag formula on every axis (not the ideal copy).
    "lag_xy_only": (EpisodeConfig(duration_s=0.25, stage=StageConfig(bandwidth_xy_hz=5000.0),
                                  motion=MotionConfig(2.0)), THETAS[:2], [1, 2], "swapped"),
    # Travel clipping that binds (the stage cannot follow the particle past 150 nm).
    "clipped": (EpisodeConfig(duration_s=0.4, stage=StageConfig(travel_xy_nm=150.0,
                                                                travel_z_nm=120.0),
                              motion=MotionConfig(4.0)), THETAS[:3], [0, 1, 2, 3], "swapped"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fused_equals_numpy_loop_and_run_episodes(case):
    base, thetas, seeds, reading = CASES[case]
    fused = evaluate_batch(thetas, base, seeds, geometry_reading=reading, backend="fused")
    numpy_loop = evaluate_batch(thetas, base, seeds, geometry_reading=reading,
                                backend="numpy")
    assert_same(fused, numpy_loop)
    assert_rows_equal_reference(fused, thetas, base, seeds, reading)


def test_cases_cover_losses_full_episodes_and_binding_clipping():
    base, thetas, seeds, _ = CASES["mixed_swapped"]
    t = evaluate_batch(thetas, base, seeds, backend="fused").metrics.tracking_time_s
    assert (t == base.duration_s).any() and (t < 0.05).any()
    base, thetas, seeds, _ = CASES["clipped"]
    clipped = evaluate_batch(thetas, base, seeds, backend="fused").metrics
    free = evaluate_batch(thetas, dataclasses.replace(base, stage=StageConfig()), seeds,
                          backend="fused").metrics
    # The clipping changes the episodes: rows that track freely are lost at the travel.
    assert (clipped.tracked_scans < free.tracked_scans).any()


def test_recorded_trajectories_and_accounting_options():
    base = EpisodeConfig(duration_s=0.2, motion=MotionConfig(4.0))
    seeds = np.array([1, 2, 9])
    # A recorded trajectory that is not the seeds' own (offset start, longer than needed).
    traj = brownian_trajectory_nm(seeds + 100, 450, 4.0, base.scan.period_s,
                                  start_nm=(30.0, -20.0, 50.0))
    for drop_lost, stop_on_loss in ((True, True), (False, True), (False, False),
                                    (True, False)):
        kwargs = {"drop_lost": drop_lost, "stop_on_loss": stop_on_loss}
        fused = evaluate_batch(THETAS, base, seeds, traj, backend="fused", **kwargs)
        numpy_loop = evaluate_batch(THETAS, base, seeds, traj, backend="numpy", **kwargs)
        assert_same(fused, numpy_loop)
    assert_rows_equal_reference(fused, THETAS, base, seeds, traj=traj)


@pytest.mark.slow
def test_long_episodes_give_identical_tracking_times():
    # 9 s (the paper's training length) at D = 1, 18,000 scans of 15 points per row, all
    # three rows tracked to the end: a float difference that flipped one count would
    # perturb the stage and show in the error sums, C-bar or T_track.
    base = EpisodeConfig(duration_s=9.0)
    seeds = np.arange(3)
    fused = evaluate_batch(THETAS[0], base, seeds, backend="fused")
    ref = run_episodes(theta_to_config(THETAS[0], base), seeds).metrics
    for f in dataclasses.fields(ref):
        np.testing.assert_array_equal(getattr(fused.metrics, f.name), getattr(ref, f.name),
                                      err_msg=f.name, strict=True)
    np.testing.assert_array_equal(fused.metrics.tracking_time_s, 9.0)
    assert fused.photon_samples == 3 * 18_000 * 15


def test_threads_give_the_same_result_and_restore_numba_setting():
    import numba

    base = EpisodeConfig(duration_s=0.2, motion=MotionConfig(2.0))
    before = numba.get_num_threads()
    results = [evaluate_batch(THETAS, base, [0, 1], backend="fused", threads=t)
               for t in range(1, kernels.max_threads() + 1)]
    for other in results[1:]:
        assert_same(results[0], other)
    assert numba.get_num_threads() == before
    for bad in (0, kernels.max_threads() + 1, 1.5, True):
        with pytest.raises(ValueError, match=r"threads = .* is invalid; expected an integer"):
            evaluate_batch(THETAS, base, [0], backend="fused", threads=bad)


def test_auto_runs_the_fused_kernel_and_falls_back_without_numba(monkeypatch):
    base = EpisodeConfig(duration_s=0.05)
    calls = []
    real = kernels.run_rows

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(kernels, "run_rows", counting)
    auto = evaluate_batch(THETAS[:2], base, [0, 1])
    assert calls
    assert_same(auto, evaluate_batch(THETAS[:2], base, [0, 1], backend="numpy"))
    # Without numba, "auto" is the numpy loop and the compiled backends are refused.
    monkeypatch.setattr(evaluator_module, "HAVE_NUMBA", False)
    calls.clear()
    assert_same(evaluate_batch(THETAS[:2], base, [0, 1]), auto)
    assert not calls
    for backend in ("fused", "numba"):
        with pytest.raises(ValueError, match=f"backend = '{backend}' requested but numba"):
            evaluate_batch(THETAS[:2], base, [0, 1], backend=backend)


def _tracked_in_worker(args):
    thetas, base, seeds = args
    return evaluate_batch(thetas, base, seeds, backend="fused", threads=1).metrics


def test_single_thread_runs_in_forked_workers_after_the_threaded_kernel():
    # Fork-based pools after the threaded path in the parent: its helper threads have
    # ended (a forked child has only the forking thread), and threads=1 runs every row in
    # the worker's own thread.
    import multiprocessing

    base = EpisodeConfig(duration_s=0.1, motion=MotionConfig(2.0))
    parent = evaluate_batch(THETAS, base, [0, 1], backend="fused",
                            threads=min(2, kernels.max_threads()))
    with multiprocessing.get_context("fork").Pool(2) as pool:
        chunks = pool.map_async(_tracked_in_worker,
                                [(THETAS[:3], base, [0, 1]), (THETAS[3:], base, [0, 1])])
        parts = chunks.get(timeout=120)
    for f in dataclasses.fields(parent.metrics):
        joined = np.concatenate([getattr(m, f.name) for m in parts])
        np.testing.assert_array_equal(joined, getattr(parent.metrics, f.name), strict=True)

"""Candidate evaluation through concurrent.futures executors equals the serial evaluation."""

import concurrent.futures as cf
import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from dh_tracker_sim.core import MotionConfig
from dh_tracker_tuning.core import EpisodeConfig
from dh_tracker_tuning.core.algorithm1 import TuneConfig, tune
from dh_tracker_tuning.core.evaluator import evaluate_batch
from dh_tracker_tuning.core.parallel import (
    EpisodeSet,
    ParallelEvaluator,
    TuningInterruptedError,
    make_executor,
)
from dh_tracker_tuning.core.recorded import RecordedEpisodes

BASE = EpisodeConfig(duration_s=0.15, motion=MotionConfig(diffusion_um2_per_s=2.0))
# Rows with different n (padding), one that loses at once (G tiny), the default.
THETA = np.array([
    [22.565, 1200.0, 15, 971.9, 62.19],
    [40.0, 1000.0, 23, 800.0, 120.0],
    [5.0, 700.0, 70, 1200.0, 10.0],
    [60.0, 1100.0, 31, 900.0, 200.0],
    [22.565, 1200.0, 16, 971.9, 62.19],
])
EPISODES = RecordedEpisodes.simulate(np.arange(5) + 100, 2.0, 300)


def assert_same(a, b):
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.seeds, b.seeds)
    for f in dataclasses.fields(a.metrics):
        np.testing.assert_array_equal(getattr(a.metrics, f.name), getattr(b.metrics, f.name),
                                      err_msg=f.name)
    assert (a.scans_run, a.scan_steps, a.photon_samples) == \
        (b.scans_run, b.scan_steps, b.photon_samples)


@pytest.fixture(scope="module")
def serial():
    return evaluate_batch(THETA, BASE, EPISODES.seeds, EPISODES.trajectories_nm,
                          backend="numpy")


@pytest.fixture(scope="module")
def serial_one():
    return evaluate_batch(THETA[1], BASE, EPISODES.seeds, EPISODES.trajectories_nm,
                          backend="numpy")


def run_both(evaluator, serial, serial_one):
    for _ in range(2):    # the second call sends the episodes by key only
        assert_same(evaluator(THETA, BASE, EPISODES.seeds, EPISODES.trajectories_nm,
                              backend="numpy"), serial)
    # A single Theta is split over episodes.
    assert_same(evaluator(THETA[1], BASE, EPISODES.seeds, EPISODES.trajectories_nm,
                          backend="numpy"), serial_one)


def test_the_serial_evaluation_differs_between_rows(serial):
    # Otherwise the equality tests below would prove little.
    c = serial.grid("mean_counts_per_scan")
    assert len({tuple(r) for r in c}) == len(THETA) and serial.metrics.lost.any() \
        and not serial.metrics.lost.all()


@pytest.mark.parametrize("blocks_per_worker", [1, 3])
def test_thread_pool_equals_serial(serial, serial_one, blocks_per_worker):
    with cf.ThreadPoolExecutor(3) as pool:
        run_both(ParallelEvaluator(pool, blocks_per_worker=blocks_per_worker), serial,
                 serial_one)


def test_no_executor_is_evaluate_batch(serial, serial_one):
    run_both(ParallelEvaluator(None), serial, serial_one)


@pytest.mark.slow
def test_process_pool_equals_serial(serial, serial_one):
    with make_executor("process", workers=2) as pool:
        evaluator = ParallelEvaluator(pool)
        assert evaluator.workers == 2
        run_both(evaluator, serial, serial_one)


#: a worker's first block, in a fresh process: the numpy backend imports no numba, and a
#: numba imported later runs one thread
WORKER_THREADS_PROBE = """
import os, sys
import numpy as np
from dh_tracker_tuning.core import EpisodeConfig, parallel
episodes = parallel.EpisodeSet.make(EpisodeConfig(duration_s=0.01), [1], None, "swapped",
                                    "numpy")
parallel._run_block(episodes.key, episodes, np.array([[22.565, 1200.0, 15, 971.9, 62.19]]),
                    0, 1, caller_pid=-1)
assert "numba" not in sys.modules, "the numpy backend imported numba"
import numba
print(os.environ["NUMBA_NUM_THREADS"], numba.get_num_threads())
"""


def test_a_numpy_backend_worker_imports_no_numba_and_limits_its_threads():
    done = subprocess.run([sys.executable, "-c", WORKER_THREADS_PROBE], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "1"]


@pytest.mark.slow
def test_process_pool_with_the_default_backend_equals_serial(serial):
    # "auto" is numba where installed: the workers compile and run it single-threaded.
    with make_executor("process", workers=2) as pool:
        for _ in range(2):
            assert_same(ParallelEvaluator(pool)(THETA, BASE, EPISODES.seeds,
                                                EPISODES.trajectories_nm), serial)


@pytest.mark.slow
def test_workers_without_the_episodes_get_them_again(serial):
    with make_executor("process", workers=2) as pool:
        evaluator = ParallelEvaluator(pool)
        assert_same(evaluator(THETA, BASE, EPISODES.seeds, EPISODES.trajectories_nm,
                              backend="numpy"), serial)
        first = dict(evaluator.stats)
        # The first round (one block per worker) carries the episodes; a worker that got
        # none of those blocks answers "not cached" once and gets them then.
        assert first["with_data"] == 2 + first["resent"]
        assert first["blocks"] == 4 + first["resent"] and first["resent"] <= 2
    # New worker processes (a restarted pool or Dask worker) have an empty cache.
    with make_executor("process", workers=2) as fresh:
        evaluator.executor = fresh
        assert_same(evaluator(THETA, BASE, EPISODES.seeds, EPISODES.trajectories_nm,
                              backend="numpy"), serial)
        assert evaluator.stats["with_data"] - first["with_data"] \
            == evaluator.stats["resent"] - first["resent"] >= 1


@pytest.mark.slow
def test_dask_local_cluster_equals_serial(serial, serial_one):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with make_executor("dask", scheduler_address=cluster.scheduler_address) as executor:
            evaluator = ParallelEvaluator(executor)
            assert evaluator.workers == 2
            run_both(evaluator, serial, serial_one)


@pytest.mark.slow
def test_tuning_through_a_process_pool_equals_serial_tuning():
    base = dataclasses.replace(BASE, duration_s=0.1)
    cfg = TuneConfig(swarm_size=4, max_iter=2, n_train_episodes=3, n_val_episodes=3,
                     t_val_s=0.05, max_restarts=0, refine_maxfev=6, backend="numpy")
    reference = tune(base, cfg)
    with make_executor("process", workers=2) as pool:
        parallel = tune(base, cfg, evaluator=ParallelEvaluator(pool))
    np.testing.assert_array_equal(parallel.theta, reference.theta)
    assert (parallel.j, parallel.rho, parallel.evaluations) == \
        (reference.j, reference.rho, reference.evaluations)
    np.testing.assert_array_equal(parallel.attempts[0].j_history, reference.attempts[0].j_history)


def test_a_stop_request_cancels_the_evaluation():
    with cf.ThreadPoolExecutor(1) as pool:
        evaluator = ParallelEvaluator(pool, workers=1, blocks_per_worker=4, stop=lambda: True)
        with pytest.raises(TuningInterruptedError, match="stopped on request"):
            evaluator(THETA, BASE, EPISODES.seeds, EPISODES.trajectories_nm, backend="numpy")


def test_episode_sets_are_keyed_by_content():
    a = EpisodeSet.make(BASE, EPISODES.seeds, EPISODES.trajectories_nm, "swapped", "numpy")
    b = EpisodeSet.make(BASE, EPISODES.seeds.copy(), EPISODES.trajectories_nm.copy(),
                        "swapped", "numpy")
    moved = EPISODES.trajectories_nm.copy()
    moved[0, 5, 0] += 1e-9
    c = EpisodeSet.make(BASE, EPISODES.seeds, moved, "swapped", "numpy")
    d = EpisodeSet.make(dataclasses.replace(BASE, gamma_nm=400.0), EPISODES.seeds,
                        EPISODES.trajectories_nm, "swapped", "numpy")
    assert a.key == b.key and len({a.key, c.key, d.key}) == 3


def test_bad_executor_options_are_refused():
    with pytest.raises(ValueError, match=r"executor = 'gpu' is invalid; expected one of"):
        with make_executor("gpu"):
            pass
    with pytest.raises(ValueError, match="needs a scheduler address"):
        with make_executor("dask"):
            pass
    with pytest.raises(ValueError, match="workers = 0 is invalid"):
        with make_executor("process", workers=0):
            pass
    with pytest.raises(ValueError, match="has no submit"):
        ParallelEvaluator(object())
    with pytest.raises(ValueError, match="blocks_per_worker = 0"):
        ParallelEvaluator(None, blocks_per_worker=0)

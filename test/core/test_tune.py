"""Algorithm 1 on recorded episodes: inputs, interruption and resume, errors."""

import dataclasses
import math

import numpy as np
import pytest

from dh_tracker_sim.core import ConfigError, MotionConfig
from dh_tracker_tuning.core import EpisodeConfig
from dh_tracker_tuning.core.algorithm1 import (
    PHASES,
    TuneConfig,
    TuningInterruptedError,
    tune,
)
from dh_tracker_tuning.core.evaluator import evaluate_batch
from dh_tracker_tuning.core.recorded import RecordedEpisodes

D = 1.0
BASE = EpisodeConfig(duration_s=0.1, motion=MotionConfig(diffusion_um2_per_s=D))
CFG = TuneConfig(swarm_size=5, max_iter=3, n_train_episodes=3, n_val_episodes=4, t_val_s=0.05,
                 max_restarts=0, refine_maxfev=8, pso_seed=3, backend="numpy")


def same_result(a, b):
    np.testing.assert_array_equal(a.theta, b.theta)
    assert (a.j, a.rho, a.evaluations, a.best_attempt, len(a.attempts)) == \
        (b.j, b.rho, b.evaluations, b.best_attempt, len(b.attempts))
    np.testing.assert_array_equal(a.mae_nm, b.mae_nm)
    for x, y in zip(a.attempts, b.attempts, strict=True):
        np.testing.assert_array_equal(x.j_history, y.j_history)
        np.testing.assert_array_equal(x.theta_history, y.theta_history)
        np.testing.assert_array_equal(x.validation.tracking_time_s, y.validation.tracking_time_s)


class Counting:
    """evaluate_batch, counting the Theta vectors it evaluates."""

    def __init__(self):
        self.thetas = 0

    def __call__(self, theta, *args, **kwargs):
        self.thetas += np.atleast_2d(theta).shape[0]
        return evaluate_batch(theta, *args, **kwargs)


def test_default_episodes_are_the_simulated_seeds():
    steps = round(BASE.duration_s * BASE.scan.rate_hz)
    train = RecordedEpisodes.simulate(CFG.train_seeds, D, steps)
    val = RecordedEpisodes.simulate(CFG.val_seeds, D, round((0.05 + 5e-4) * 2000))
    same_result(tune(BASE, CFG), tune(BASE, CFG, train=train, validation=val))


def test_recorded_episodes_are_what_is_optimised():
    steps = round(BASE.duration_s * BASE.scan.rate_hz)
    # Longer recordings than the training length: the first scans are used.
    recorded = RecordedEpisodes.simulate([40, 41, 42, 43], D, steps + 50)
    res = tune(BASE, CFG, train=recorded)
    assert res.n_train_episodes == 4 and res.n_val_episodes == CFG.n_val_episodes
    # The reported J is J(theta) on exactly those episodes.
    ev = evaluate_batch(res.theta, BASE, recorded.seeds, recorded.trajectories_nm,
                        backend="numpy")
    t = ev.metrics.tracking_time_s
    c = ev.metrics.mean_counts_per_scan
    j = t.mean() - CFG.alpha * np.nanmean(c) - CFG.lambda_std * t.std(ddof=1)
    assert res.j == pytest.approx(j, rel=1e-12, abs=1e-12)
    # And the simulated default (other seeds) gives another optimisation.
    assert tune(BASE, CFG).attempts[0].j_history.tolist() != res.attempts[0].j_history.tolist()


def test_progress_reports_every_phase_in_order():
    seen = []
    res = tune(BASE, CFG, callback=seen.append)
    phases = [p.phase for p in seen]
    assert set(phases) == set(PHASES)
    assert phases[:CFG.max_iter] == ["PSO"] * CFG.max_iter and phases[-2:] == ["VALIDATE", "DONE"]
    assert [p.iteration for p in seen[:CFG.max_iter]] == [1, 2, 3]
    assert all(math.isnan(p.rho) for p in seen if p.phase in ("PSO", "REFINE"))
    assert seen[-1].rho == res.rho and seen[-1].best_j == res.j
    np.testing.assert_array_equal(seen[-1].best_theta, res.theta)
    assert seen[-1].evaluations == res.evaluations
    evals = [p.evaluations for p in seen]
    assert evals == sorted(evals)
    # PSO: the swarm per iteration, refinement: one each, validation: one.
    attempt = res.attempts[0]
    assert res.evaluations == attempt.pso.nfev + attempt.refined.nfev + 1
    assert attempt.theta_history.shape == (CFG.max_iter, 5)
    np.testing.assert_array_equal(attempt.theta_history[-1], attempt.pso.x)


#: rho* = 1 cannot be met: a restart, two attempts
RESTARTING = dataclasses.replace(CFG, rho_star=1.0, max_restarts=1)


@pytest.fixture(scope="module")
def restarting_reference():
    """The uninterrupted tuning with ``RESTARTING``, once for every interruption case."""
    return tune(BASE, RESTARTING)


@pytest.mark.slow
@pytest.mark.parametrize("stop_at", [("PSO", 2), ("REFINE", 4), ("VALIDATE", 3)])
def test_interrupted_tuning_resumes_to_the_identical_result(tmp_path, stop_at,
                                                            restarting_reference):
    cfg = RESTARTING
    reference = restarting_reference
    assert len(reference.attempts) == 2

    phase, iteration = stop_at

    def stop(progress):
        # Stop in the last attempt, so that the rerun must replay everything before it.
        return progress.attempt == 1 and progress.phase == phase \
            and progress.iteration >= iteration

    first = Counting()
    with pytest.raises(TuningInterruptedError, match="stopped on request"):
        tune(BASE, cfg, checkpoint_dir=tmp_path, callback=stop, evaluator=first)
    again = Counting()
    resumed = tune(BASE, cfg, checkpoint_dir=tmp_path, evaluator=again)
    same_result(resumed, reference)
    # Nothing done before the interruption is evaluated again: attempt 0 is read back,
    # attempt 1's PSO continues from its checkpoint, its refinement replays its log.
    total = reference.evaluations - len(reference.attempts)    # less the validations
    assert first.thetas + again.thetas <= total + CFG.swarm_size
    assert again.thetas < total - reference.attempts[0].evaluations + 1


@pytest.mark.slow
def test_resume_false_starts_over(tmp_path):
    first = tune(BASE, CFG, checkpoint_dir=tmp_path)
    counter = Counting()
    again = tune(BASE, CFG, checkpoint_dir=tmp_path, resume=False, evaluator=counter)
    # every evaluation again (less the validation, which Counting does not see)
    assert counter.thetas == first.evaluations - 1
    same_result(again, first)


def test_checkpoints_of_other_episodes_are_refused(tmp_path):
    tune(BASE, CFG, checkpoint_dir=tmp_path)
    other = RecordedEpisodes.simulate([7, 8, 9], D, 200)
    with pytest.raises(ValueError, match="checkpoint_key"):
        tune(BASE, CFG, train=other, checkpoint_dir=tmp_path)


def test_bad_episodes_are_refused():
    steps = 200
    with pytest.raises(ConfigError, match=r"training episodes have D = 4 um\^2/s but the "
                                          r"tuning is for D = 1 um\^2/s"):
        tune(BASE, CFG, train=RecordedEpisodes.simulate([1, 2, 3], 4.0, steps))
    with pytest.raises(ConfigError, match="sampled at 1000 Hz but the tracker runs at 2000 Hz"):
        tune(BASE, CFG, train=RecordedEpisodes.simulate([1, 2, 3], D, steps, rate_hz=1000.0))
    with pytest.raises(ConfigError, match=r"training episodes last 0.05 s \(100 scans\) but a "
                                          r"training episode of 0.1 s needs 200 scans"):
        tune(BASE, CFG, train=RecordedEpisodes.simulate([1, 2, 3], D, 100))
    with pytest.raises(ConfigError, match=r"validation episodes last 0.05 s \(100 scans\) but "
                                          r"validation with t_val = 0.05 s"):
        tune(BASE, CFG, validation=RecordedEpisodes.simulate([90, 91], D, 100))
    with pytest.raises(ConfigError, match=r"share seeds \[1\]"):
        tune(BASE, CFG, train=RecordedEpisodes.simulate([0, 1, 2], D, steps),
             validation=RecordedEpisodes.simulate([1, 5], D, 150))
    with pytest.raises(ConfigError, match="1 training episode"):
        tune(BASE, CFG, train=RecordedEpisodes.simulate([5], D, steps))
    with pytest.raises(ValueError, match="backend = 'gpu' is invalid"):
        tune(BASE, dataclasses.replace(CFG, backend="gpu"))
    with pytest.raises(ConfigError, match="backend = ''"):
        TuneConfig(backend="")

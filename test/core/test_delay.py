"""Loop delay in lockstep: the reference runner with an injected delay of m scans shows the
predicted stability of the two control laws.

For a still particle at an offset the error of eq. (8) obeys e[k+1] = (1 - a) e[k-m]
(a = K J, the loop gain): stable for any m, but it corrects once per m + 1 scans. The
delay-compensated command (core.tracker.compensated_command_nm) with the loop gain a
corrects at the undelayed rate: after the m scans the delay itself costs, its error
follows the undelayed loop's.
"""

from __future__ import annotations

import numpy as np
import pytest

from dh_tracker_control.core.tracker import (
    ControllerConfig,
    Estimate,
    SingleScanEstimator,
    compensated_command_nm,
    next_command_nm,
)
from dh_tracker_tuning.core.episode import EpisodeConfig, run_episodes

B = 300
OFFSET_NM = 100.0


def x_error(delay: int, gains=None, scans: int = 30) -> np.ndarray:
    """Mean x error of the stage (offset - x_s) over a batch, still particle."""
    config = EpisodeConfig(duration_s=scans / 2000)
    trajectory = np.zeros((B, scans, 3))
    trajectory[:, :, 0] = OFFSET_NM
    run = run_episodes(config, np.arange(B), trajectories_nm=trajectory, record=True,
                       stop_on_loss=False, delay_scans=delay, compensation_loop_gains=gains)
    return OFFSET_NM - run.trace.stage_nm[:, :, 0].mean(axis=0)


def test_no_delay_compensation_changes_nothing():
    np.testing.assert_array_equal(x_error(0), x_error(0, (0.24, 0.24, 0.07)))


@pytest.mark.parametrize("m", [1, 3])
def test_eq8_with_a_delay_of_m_scans_corrects_once_per_m_plus_1_scans(m):
    undelayed, delayed = x_error(0), x_error(m)
    # the m + 1 scans after each correction are measured at the same position
    for j in range(4):
        block = delayed[1 + j * (m + 1): 1 + (j + 1) * (m + 1)]
        assert np.ptp(block) < 0.1 * OFFSET_NM * 0.8 ** j + 3.0
    # and each block has the error the undelayed loop has after j corrections
    steps = [1 + j * (m + 1) for j in range(5)]
    np.testing.assert_allclose(delayed[steps], undelayed[1:6], rtol=0.15, atol=3.0)
    assert abs(delayed[-1]) < abs(delayed[1])          # stable: it converges


def test_compensated_command_with_a_delay_corrects_at_the_undelayed_rate():
    m, a = 3, (0.24, 0.24, 0.07)
    undelayed, eq8, compensated = x_error(0), x_error(m), x_error(m, a)
    # scans 1..m+1 wait for the first correction; then it follows the undelayed loop
    np.testing.assert_allclose(compensated[m + 1: m + 8], undelayed[1:8], rtol=0.2, atol=4.0)
    assert abs(compensated[12]) < 0.6 * abs(eq8[12])


def test_single_scan_compensated_command_equals_the_batch_one():
    est = Estimate(3.0, -2.0, 0.1, 40)
    config = ControllerConfig()
    centre, last, loop = [10.0, -5.0, 2.0], [12.0, -4.0, 1.0], [0.24, 0.24, 0.07]
    single = SingleScanEstimator.compensated_command_nm(centre, last, est,
                                                        config.gains.tolist(), loop)
    batch = compensated_command_nm(centre, last, est, config, loop)
    assert single == batch.tolist()
    # no delay (the last command is the centre): eq. (8)
    same = compensated_command_nm(centre, centre, est, config, loop)
    np.testing.assert_allclose(same, next_command_nm(centre, est, config), rtol=0, atol=1e-12)

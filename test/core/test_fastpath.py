"""The single-scan fast paths equal the batch core functions exactly.

The nodes measure and estimate one scan at a time with SingleScanMeasurer and
SingleScanEstimator; the reference runner and the evaluator use the batch numpy functions.
Lockstep equivalence of the graph needs the same counts bit for bit, so these tests compare
the fast paths with the batch functions (single-scan and batched calls) over many random
configurations and positions, with ``==`` on counts and on floats.
"""

import math

import numpy as np
import pytest

from dh_tracker_control.core.tracker import (
    ControllerConfig,
    SingleScanEstimator,
    estimate,
    next_command_nm,
)
from dh_tracker_sim.core.config import PsfConfig, ScanConfig
from dh_tracker_sim.core.instrument import (
    SingleScanMeasurer,
    expected_scan_counts,
    measure_scan,
)
from dh_tracker_sim.core.physics import scan_angles_rad


def random_case(rng):
    psf = PsfConfig(peak_counts=float(rng.choice([22.565, rng.uniform(0.0, 300.0)])),
                    lobe_radius_nm=float(rng.uniform(100.0, 2000.0)),
                    lobe_sigma_nm=float(rng.uniform(50.0, 500.0)),
                    rotation_rad_per_nm=float(10 ** rng.uniform(-4, -1)),
                    background_counts=float(rng.uniform(0.0, 20.0)))
    scan = ScanConfig(n_points=int(rng.choice([3, 15, int(rng.integers(3, 80))])),
                      scan_radius_nm=float(rng.uniform(200.0, 3000.0)))
    return psf, scan


@pytest.mark.parametrize("case_seed", range(40))
def test_measurer_equals_measure_scan(case_seed):
    rng = np.random.default_rng(case_seed)
    psf, scan = random_case(rng)
    fast = SingleScanMeasurer(psf, scan)
    batch = 25
    stage = rng.normal(0.0, 800.0, (batch, 3))
    particle = stage + rng.normal(0.0, 600.0, (batch, 3))
    seeds = rng.integers(0, 2**62, batch, dtype=np.uint64)
    steps = rng.integers(0, 10**6, batch)
    batched = measure_scan(seeds, steps, stage, particle, psf, scan)
    batched_rate = expected_scan_counts(stage, particle, psf, scan)
    for b in range(batch):
        counts = fast.counts(int(seeds[b]), int(steps[b]), stage[b].tolist(),
                             particle[b].tolist())
        single = measure_scan(int(seeds[b]), int(steps[b]), stage[b], particle[b], psf, scan)
        assert counts == single.tolist() == batched[b].tolist()
        rate = fast.expected(stage[b], particle[b])
        assert rate == expected_scan_counts(stage[b], particle[b], psf, scan).tolist()
        assert rate == batched_rate[b].tolist()


def test_measurer_counts_are_photon_counts_at_high_and_zero_rate():
    """Rates near the limit and exactly zero take the same branches as the batch path."""
    scan = ScanConfig(n_points=15)
    for peak, background in ((300.0, 50.0), (0.0, 0.0)):
        psf = PsfConfig(peak_counts=peak, background_counts=background)
        fast = SingleScanMeasurer(psf, scan)
        for step in range(200):
            stage = [0.0, 0.0, 0.0]
            particle = [10.0 * math.sin(step), 5.0, -3.0 * step]
            expected = measure_scan(7, step, stage, particle, psf, scan).tolist()
            assert fast.counts(7, step, stage, particle) == expected
    assert set(fast.counts(7, 3, [0.0] * 3, [0.0] * 3)) == {0}


def random_counts(rng, n):
    kind = rng.integers(0, 4)
    if kind == 0:
        return np.zeros(n, dtype=np.int64)             # no photons: theta_hat = 0
    if kind == 1:
        return rng.integers(0, 3, n)                   # many ties between peaks
    return rng.poisson(rng.uniform(0.5, 40.0), n)


@pytest.mark.parametrize("case_seed", range(40))
def test_estimator_equals_estimate_and_next_command(case_seed):
    rng = np.random.default_rng(1000 + case_seed)
    n = int(rng.choice([3, 15, int(rng.integers(3, 80))]))
    angles = scan_angles_rad(n) if rng.random() < 0.5 else np.sort(rng.uniform(-4, 4, n))
    min_sep = float(rng.choice([math.pi / 4, rng.uniform(0.0, math.pi)]))
    config = ControllerConfig(k1_nm_per_count=float(rng.uniform(0, 10)),
                              k3_nm_per_rad=float(rng.uniform(0, 100)),
                              xy_error_sign=int(rng.choice([-1, 1])),
                              min_peak_separation_rad=min_sep)
    fast = SingleScanEstimator(min_sep)
    batch = 30
    counts = np.array([random_counts(rng, n) for _ in range(batch)])
    centres = rng.normal(0.0, 1000.0, (batch, 3))
    batched = estimate(counts, angles, min_sep)
    batched_cmd = next_command_nm(centres, batched, config)
    gains = config.gains.tolist()
    for b in range(batch):
        wire = counts[b].astype(np.uint32).tolist()      # as the tracker gets them
        got = fast.estimate(wire, angles.tolist())
        ref = estimate(counts[b], angles, min_sep)
        for field in ("e_x", "e_y", "theta_hat", "total"):
            assert getattr(got, field) == float(getattr(ref, field))
            assert getattr(got, field) == float(getattr(batched, field)[b])
        command = fast.command_nm(centres[b].tolist(), got, gains)
        assert command == next_command_nm(centres[b], ref, config).tolist()
        assert command == batched_cmd[b].tolist()


def test_estimator_rebuilds_its_tables_for_new_angles_and_checks_lengths():
    fast = SingleScanEstimator()
    counts = [0, 9, 0, 0, 0, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0]
    a15 = scan_angles_rad(15)
    assert fast.estimate(counts, a15.tolist()).theta_hat == float(estimate(counts, a15).theta_hat)
    shifted = a15 + 0.3
    assert fast.estimate(counts, shifted.tolist()).theta_hat == float(
        estimate(counts, shifted).theta_hat)
    with pytest.raises(ValueError, match="14 angles for 15 counts"):
        fast.estimate(counts, a15[:14].tolist())

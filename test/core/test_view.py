"""The live view's pure cores: markers, trails, lobes, loop timing and the running T / E_xy
(dh_tracker_common.core.view, dh_tracker_control.core.view, dh_tracker_sim.core.view)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dh_tracker_common.core.validation import ConfigError
from dh_tracker_common.core.view import (
    Trail,
    ViewSettings,
    count_colours,
    lobe_split,
    peak_points,
)
from dh_tracker_control.core.tracker import estimate
from dh_tracker_control.core.view import ScanView, TrackerView, summarise_loop_timing
from dh_tracker_sim.core.physics import scan_angles_rad
from dh_tracker_sim.core.view import EpisodeSummary, SimView, TruthSample


def test_the_two_lobe_points_are_the_ones_theta_hat_is_drawn_through():
    rng = np.random.default_rng(0)
    angles = scan_angles_rad(15)
    for _ in range(200):
        counts = rng.poisson(rng.uniform(0.2, 8.0, size=15))
        est = estimate(counts, angles)
        peaks = peak_points(counts, angles)
        if counts.sum() == 0:
            assert peaks is None
            continue
        a1, a2 = angles[list(peaks)]
        direction = math.atan2(math.sin(a2) - math.sin(a1), math.cos(a2) - math.cos(a1))
        theta = (direction + math.pi / 2) % math.pi - math.pi / 2
        assert theta == pytest.approx(float(est.theta_hat), abs=1e-12)
        assert counts[peaks[0]] == counts.max()


def test_each_point_counts_for_the_nearer_lobe():
    angles = scan_angles_rad(8)
    counts = np.array([9, 1, 2, 0, 7, 3, 1, 4])
    peaks = peak_points(counts, angles)
    assert peaks == (0, 4)
    first, second = lobe_split(counts, angles, peaks)
    # points 2 and 6 lie exactly between the peaks: they count for neither
    assert (first, second) == (9 + 1 + 4, 7 + 0 + 3)
    assert first + second == counts.sum() - counts[2] - counts[6]


def test_count_colours_run_from_the_dark_end_to_the_bright_end():
    rgba = count_colours([0, 5, 10, 10])
    assert rgba.shape == (4, 4) and np.all((rgba >= 0) & (rgba <= 1))
    assert np.allclose(rgba[2], rgba[3])
    brightness = rgba[:, :3].sum(axis=1)
    assert brightness[0] < brightness[1] < brightness[2]
    assert np.allclose(count_colours([0, 0])[:, :3], count_colours([0])[0, :3])


def test_a_trail_keeps_its_last_points_and_ignores_non_finite_ones():
    trail = Trail(3)
    for i in range(5):
        trail.append((i, 0, 0))
    trail.append((math.nan, 0, 0))
    assert trail.points_m()[:, 0].tolist() == [2, 3, 4]
    trail.clear()
    assert trail.points_m().shape == (0, 3)


def test_view_settings_name_a_bad_value():
    with pytest.raises(ConfigError, match="display_rate_hz = 0"):
        ViewSettings(display_rate_hz=0)
    assert ViewSettings(display_rate_hz=30, trail_s=2).trail_points == 60


def _scan(index, episode=0, centre=(0.0, 0.0, 0.0), counts=None, **kw):
    angles = scan_angles_rad(15)
    counts = np.arange(15) % 4 if counts is None else np.asarray(counts)
    return ScanView(stamp_s=100.0 + index * 5e-4, scan_index=index, episode_index=episode,
                    centre_m=centre, radius_m=1.2e-6, angles_rad=angles, counts=counts,
                    dwell_time_s=5e-4 / 15, **kw)


def test_the_tracker_view_draws_the_scan_and_restarts_its_trail_per_episode():
    view = TrackerView(ViewSettings(trail_s=1.0))
    for k in range(5):
        markers = view.update(_scan(k, centre=(k * 1e-7, 0.0, 0.0)))
    by_ns = {m.ns: m for m in markers}
    assert by_ns["scan_centre_trail"].points[:, 0] == pytest.approx([0, 0.1, 0.2, 0.3, 0.4])
    points = by_ns["scan_points"]
    assert points.points.shape == (15, 3) and points.colours.shape == (15, 4)
    # the points lie on the scan circle (1.2 um radius, display units = um)
    radii = np.hypot(points.points[:, 0] - 0.4, points.points[:, 1])
    assert radii == pytest.approx(np.full(15, 1.2))
    assert "no estimate" in by_ns["tracker_text"].text
    assert by_ns["tracker_text"].text.startswith("t = 0.002 s  scan 4")   # from scan 0
    assert "command" not in by_ns
    markers = view.update(_scan(0, episode=1, lock_state=1, theta_hat_rad=0.5,
                                command_m=(1e-7, 0.0, 0.0)))
    by_ns = {m.ns: m for m in markers}
    assert len(by_ns["scan_centre_trail"].points) == 1
    assert "locked" in by_ns["tracker_text"].text and "+29 deg" in by_ns["tracker_text"].text
    assert by_ns["command"].position == pytest.approx((0.1, 0.0, 0.0))
    assert view.lobe_counts(_scan(1, counts=np.zeros(15, int))) is None


def test_loop_timing_summary():
    s = summarise_loop_timing(100, [-1, 99, 100, 100, 102], [True, False, True, False, False],
                              [math.nan, 1e-4, -2e-5, 3e-4, 5e-5])
    # scans 101..104 positioned by commands of 99, 100, 100, 102: delays 2, 2, 3, 2
    assert s.delay_scans == pytest.approx((2 + 2 + 3 + 2) / 4)
    assert s.miss_fraction == pytest.approx(2 / 5)
    assert s.min_slack_s == pytest.approx(-2e-5)
    empty = summarise_loop_timing(0, [-1], [True], [math.nan])
    assert math.isnan(empty.delay_scans) and math.isnan(empty.min_slack_s)


def test_the_sim_view_runs_t_and_e_xy_until_the_loss_then_shows_the_result():
    view = SimView(ViewSettings(), gamma_m=500e-9)
    view.start(0, start_s=0.0)
    errors_nm = [30.0, 40.0, 50.0, 600.0, 20.0]
    for i, e in enumerate(errors_nm):
        view.update(TruthSample(stamp_s=0.1 * (i + 1), particle_m=(e * 1e-9, 0.0, 0.0),
                                centre_m=(0.0, 0.0, 0.0), radius_m=1.2e-6))
    # lost at the fourth sample (t = 0.4 s); E_xy over the three tracked ones
    assert view.tracking_time_s == pytest.approx(0.4)
    assert view.error_xy_m == pytest.approx(40e-9)
    markers = view.update(TruthSample(stamp_s=0.6, particle_m=(0.0, 0.0, 0.0)))
    assert {m.ns for m in markers} == {"particle_trail", "particle", "sim_text"}
    assert "lost" in markers[-1].text and "E_xy ~ 40 nm" in markers[-1].text
    view.finish(EpisodeSummary(0, 0.39, 41e-9, True))
    text = view.update(TruthSample(stamp_s=0.7, particle_m=(0.0, 0.0, 0.0)))[-1].text
    assert "T_track = 0.390 s" in text and "E_xy = 41 nm" in text
    view.start(1, start_s=1.0)
    assert len(view.trail) == 0 and math.isnan(view.error_xy_m)


def test_the_particle_from_the_seed_is_the_ground_truth_a_graph_records(tmp_path):
    """truth_from_seed: scan heads read from the recorded CDR bytes and the START event
    give the ground truth the bag holds, scan by scan."""
    from dh_tracker_bag.core import BagReader
    from dh_tracker_common.core.cdr import unpack_photon_scan_head
    from dh_tracker_sim.core.view import ScanHead, TruthFromSeed
    from dh_tracker_tuning.episode_bags import library_config, write_episode_bag

    def scan_head(cdr: bytes) -> ScanHead:
        h = unpack_photon_scan_head(cdr)
        return ScanHead(h.sec * 10**9 + h.nanosec, h.scan_index, h.episode_index, h.centre_m,
                        h.radius_m)

    write_episode_bag(tmp_path / "bag", seed=11, config=library_config(2.0, 0.05))
    with BagReader(tmp_path / "bag") as reader:
        start = next(m for _, m in reader.read(["/episode/event"])["/episode/event"]
                     if m.event == 0)
        truth = [m for _, m in reader.read(["/particle/ground_truth"])
                 ["/particle/ground_truth"]]
        raws = list(reader.messages(["/photon_scan"]))
        scans = [reader.decode(m) for m in raws]
    seeded = TruthFromSeed(rate_hz=2000.0)
    heads = [scan_head(m.data) for m in raws]
    assert seeded.position_m(0, 5) is None            # neither START nor scan 0 yet
    for head in heads:
        seeded.scan(head)
    seeded.start(start.episode_index, start.seed, start.diffusion_coefficient, start.duration)
    for head, scan, t in zip(heads, scans, truth, strict=True):
        assert (head.scan_index, head.episode_index) == (scan.scan_index, scan.episode_index)
        assert head.centre_m == (scan.centre.x, scan.centre.y, scan.centre.z)
        assert head.radius_m == scan.radius
        assert head.stamp_ns == scan.header.stamp.sec * 10**9 + scan.header.stamp.nanosec
        p = seeded.position_m(head.episode_index, head.scan_index)
        assert p == pytest.approx((t.point.x, t.point.y, t.point.z), abs=1e-15)
    assert seeded.position_m(0, len(heads) + 10) is None
    with pytest.raises(ValueError, match="not a CDR"):
        scan_head(b"\x07" * 40)

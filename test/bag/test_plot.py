"""`plot BAG -o run.png`: one episode of a bag as arrays and as a figure, on small bags made
in tmp_path: a lockstep episode bag (ground truth, events, result, /clock) and a copy
as a hardware run would record it (no ground truth, no events, loop/timing batches)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from bag_helpers import BAG_BIN

from dh_tracker_bag.core import BagReader, BagWriter, make_typestore
from dh_tracker_bag.core.plot import draw_run, plot_run
from dh_tracker_bag.core.run import TOPICS, load_run
from dh_tracker_common.core.view import lobe_split, peak_points
from dh_tracker_tuning.episode_bags import library_config, write_episode_bag

DURATION_S = 0.2
BATCH = 50
TIMING = "dh_tracker_msgs/msg/LoopTiming"
WALL_S = 1_800_000_000          # a wall-clock stamp (2027), s


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("plot") / "lockstep"
    write_episode_bag(path, seed=3, config=library_config(1.0, DURATION_S))
    return path


@pytest.fixture(scope="module")
def hardware_bag(lockstep_bag, tmp_path_factory):
    """The lockstep bag's scans, commands, states and estimates on a wall clock (stamps
    moved by WALL_S), without what only a simulation has, plus LoopTiming batches:
    command of scan k - 2 positions scan k, every 7th scan a deadline miss."""
    store = make_typestore(["dh_tracker_msgs/msg/PhotonScan",
                            "dh_tracker_msgs/msg/TrackerEstimate", TIMING])
    path = tmp_path_factory.mktemp("plot") / "hardware"
    drop = {TOPICS["truth"], TOPICS["event"], TOPICS["result"], TOPICS["clock"]}
    T = store.types
    with BagReader(lockstep_bag) as reader, BagWriter(path, typestore=store) as writer:
        channels = {t.topic: writer.add_topic(t.topic, t.msgtype) for t in reader.topics()
                    if t.topic not in drop}
        for m in reader.messages(list(channels)):
            msg = reader.decode(m)
            msg.header.stamp.sec += WALL_S
            writer.write(channels[m.topic], m.timestamp_ns + WALL_S * 10**9,
                         store.serialize_cdr(msg, m.msgtype))
        n = int(round(DURATION_S * 2000))
        timing = writer.add_topic(TOPICS["timing"], TIMING)
        for first in range(0, n, BATCH):
            k = np.arange(first, min(first + BATCH, n))
            stamp = T["builtin_interfaces/msg/Time"](sec=WALL_S, nanosec=int(first * 5e5))
            msg = T[TIMING](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""), episode_index=0,
                first_scan_index=first, loop_delay_scans=1,
                command_scan_index=np.where(k >= 2, k - 2, -1).astype(np.int64),
                deadline_missed=(k % 7 == 0), slack=np.where(k % 7 == 0, -1e-5, 2e-4),
                # the simulator's scan centres and counts: a driver may leave them empty
                scan_centre_x=np.zeros(0), scan_centre_y=np.zeros(0),
                scan_centre_z=np.zeros(0), total_counts=np.zeros(0, dtype=np.uint32),
                points_per_scan=0)
            writer.write(timing, WALL_S * 10**9 + int(first * 5e5),
                         store.serialize_cdr(msg, TIMING))
    return path


def test_a_lockstep_bag_loads_with_its_ground_truth(lockstep_bag):
    run = load_run(lockstep_bag)
    n = int(round(DURATION_S * 2000))
    assert run.t.size == n and run.lockstep and run.seed == 3
    assert run.t == pytest.approx(np.arange(n) * 5e-4)
    assert run.missing == [f"{TOPICS['timing']} (loop delay and deadline misses)"]
    # the error is particle - scan centre, scan by scan, as the bag has them
    with BagReader(lockstep_bag) as reader:
        truth = [m for _, m in reader.read([TOPICS["truth"]])[TOPICS["truth"]]]
        scans = [m for _, m in reader.read([TOPICS["scan"]])[TOPICS["scan"]]]
    expected = np.array([[t.point.x - s.centre.x, t.point.y - s.centre.y,
                          t.point.z - s.centre.z] for t, s in zip(truth, scans, strict=True)])
    assert run.error_m == pytest.approx(expected, abs=1e-15)
    lobes = [lobe_split(s.counts, s.angles, peak_points(s.counts, s.angles)) for s in scans[:20]]
    assert run.lobe_counts[:20].tolist() == [list(x) for x in lobes]
    assert run.est_t.size == n and run.tracking_time_s is not None


def test_a_hardware_bag_draws_what_it_has_and_names_what_it_lacks(hardware_bag, lockstep_bag,
                                                                  tmp_path):
    run = load_run(hardware_bag)
    assert run.truth_m is None and run.error_m is None and not run.lockstep
    assert run.t == pytest.approx(load_run(lockstep_bag).t, abs=1e-9)
    assert run.missing == [f"{TOPICS['truth']} (particle path and true errors)"]
    n = int(round(DURATION_S * 2000))
    k = np.arange(n)
    assert run.deadline_missed.tolist() == (k % 7 == 0).tolist()
    assert run.delay_scans[2:] == pytest.approx(np.full(n - 2, 2.0))
    assert np.isnan(run.delay_scans[:2]).all()
    png = tmp_path / "hw.png"
    line = plot_run(hardware_bag, png)
    assert line == "not in the bag: /particle/ground_truth (particle path and true errors)"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_command(lockstep_bag, hardware_bag, tmp_path):
    png = tmp_path / "run.png"
    done = subprocess.run([str(BAG_BIN / "plot"), str(lockstep_bag), "-o", str(png)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"wrote {png}") and png.stat().st_size > 50_000
    missing = subprocess.run([str(BAG_BIN / "plot"), str(tmp_path / "nope"), "-o", str(png)],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "nope" in missing.stderr and "Traceback" not in missing.stderr
    other = subprocess.run([str(BAG_BIN / "plot"), str(hardware_bag), "--episode", "4",
                            "-o", str(png)], capture_output=True, text=True, timeout=60)
    assert other.returncode == 2
    assert "has no scans of episode 4; it has episodes 0" in other.stderr


def test_a_bag_without_scans_is_refused_in_one_line(tmp_path):
    store = make_typestore()
    with BagWriter(tmp_path / "empty", typestore=store) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String")
    with pytest.raises(Exception, match="has no /photon_scan messages"):
        load_run(tmp_path / "empty")


def test_draw_run_without_estimates(lockstep_bag, tmp_path):
    run = load_run(lockstep_bag)
    run.est_t = np.zeros(0)
    draw_run(run, tmp_path / "a.png")
    assert (tmp_path / "a.png").stat().st_size > 0


def test_missing_scans_break_the_lines():
    from dh_tracker_bag.core.plot import _gapped, _mean

    t, xy = _gapped(np.array([0, 1, 2, 5, 6]), np.arange(5.0), np.arange(10.0).reshape(5, 2))
    assert np.isnan(t[3]) and t[[0, 1, 2, 4, 5]].tolist() == [0, 1, 2, 3, 4]
    assert np.isnan(xy[3]).all() and xy[4].tolist() == [6.0, 7.0]
    m = _mean(t, 3)
    assert np.isnan(m[3]) and m[1] == pytest.approx(1.0) and m[2] == pytest.approx(1.5)

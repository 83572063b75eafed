"""Episode bags without ROS: library bags hold the reference run; load_episodes gives the
tuner's RecordedEpisodes and refuses inconsistent sets."""

from __future__ import annotations

import numpy as np
import pytest

from dh_tracker_bag.core import BagError, BagReader
from dh_tracker_tuning.core import EpisodeConfig, run_episodes
from dh_tracker_tuning.core.recorded import RecordedEpisodes
from dh_tracker_tuning.episode_bags import (
    TOPICS,
    library_config,
    load_episodes,
    write_episode_bag,
    write_library,
)
from dh_tracker_tuning.episode_library import main as library_main

DURATION_S = 0.2     # 400 scans


def test_library_bags_load_as_the_seeds_own_episodes(tmp_path):
    write_library(tmp_path, [3, 4, 5], [1.0], DURATION_S)
    got = load_episodes(tmp_path / "d_1um2_per_s")
    want = RecordedEpisodes.simulate([3, 4, 5], 1.0, 400)
    assert got.seeds.tolist() == [3, 4, 5]
    assert got.rate_hz == 2000.0 and got.diffusion_um2_per_s == 1.0
    # nm -> m on the wire -> nm: equal to rounding (1e-9 nm)
    np.testing.assert_allclose(got.trajectories_nm, want.trajectories_nm, rtol=0, atol=1e-9)
    assert got.sources[0].endswith("d_1um2_per_s/seed_000003")
    # a glob and a list of bag directories give the same set
    globbed = load_episodes(str(tmp_path / "d_1um2_per_s" / "seed_*"))
    assert globbed.seeds.tolist() == [3, 4, 5]
    # the library simulates its seeds as one batch: each bag equals the bag written alone
    write_episode_bag(tmp_path / "alone", seed=4, config=library_config(1.0, DURATION_S))
    with BagReader(tmp_path / "d_1um2_per_s" / "seed_000004") as a, \
            BagReader(tmp_path / "alone") as b:
        assert [m.data for m in a.messages()] == [m.data for m in b.messages()]


def test_resume_finishes_an_interrupted_library(tmp_path):
    write_library(tmp_path / "full", [0, 1, 2], [1.0], DURATION_S, reference_run=False)
    part = tmp_path / "part"
    write_library(part, [0, 1], [1.0], DURATION_S, reference_run=False)
    # seed 1 was being written when the run stopped: no metadata.yaml, a cut MCAP file
    bag1 = part / "d_1um2_per_s" / "seed_000001"
    (bag1 / "metadata.yaml").unlink()
    mcap = next(bag1.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:1000])
    with pytest.raises(BagError, match="exists already"):          # plain writing refuses
        write_library(part, [0, 1, 2], [1.0], DURATION_S, reference_run=False)
    kept = (part / "d_1um2_per_s" / "seed_000000" / "metadata.yaml").stat().st_mtime_ns
    calls = []
    written = write_library(part, [0, 1, 2], [1.0], DURATION_S, reference_run=False,
                            resume=True, progress=lambda i, n, _: calls.append((i, n)))
    assert [w.seed for w in written] == [1, 2]                     # the complete bag is kept
    assert calls == [(1, 2), (2, 2)]                               # progress counts the rest
    assert (part / "d_1um2_per_s" / "seed_000000" / "metadata.yaml").stat().st_mtime_ns == kept
    for seed in (0, 1, 2):
        name = f"d_1um2_per_s/seed_{seed:06d}"
        with BagReader(part / name) as a, BagReader(tmp_path / "full" / name) as b:
            assert [m.data for m in a.messages()] == [m.data for m in b.messages()]


def test_reference_run_in_the_bag_is_the_core_runner(tmp_path):
    config = library_config(1.0, DURATION_S)
    write_episode_bag(tmp_path / "bag", seed=7, config=config)
    ref = run_episodes(config, [7], record=True, stop_on_loss=False)
    with BagReader(tmp_path / "bag") as bag:
        data = bag.read([TOPICS["photon_scan"], TOPICS["stage_command"],
                         TOPICS["episode_result"], TOPICS["episode_event"]])
    scans = [m for _, m in data[TOPICS["photon_scan"]]]
    commands = np.array([[m.point.x, m.point.y, m.point.z]
                         for _, m in data[TOPICS["stage_command"]]]) * 1e9
    assert [s.scan_index for s in scans] == list(range(400))
    assert np.array_equal(np.array([s.counts for s in scans]), ref.trace.counts[0])
    np.testing.assert_allclose(commands, ref.trace.command_nm[0], rtol=0, atol=1e-9)
    stamps = [t for t, _ in data[TOPICS["photon_scan"]]]
    assert stamps == [k * 500_000 for k in range(400)]           # the lockstep clock
    (_, result), = data[TOPICS["episode_result"]]
    assert result.seed == 7 and result.tracking_time == pytest.approx(
        float(ref.metrics.tracking_time_s[0]))
    events = [m.event for _, m in data[TOPICS["episode_event"]]]
    assert events == [0, 1]


def test_mixed_d_lengths_and_missing_bags_are_refused(tmp_path):
    write_library(tmp_path / "a", [0], [1.0, 2.0], DURATION_S)
    with pytest.raises(BagError, match=r"2 different D values: 1 um\^2/s .*2 um\^2/s"):
        load_episodes(tmp_path / "a")
    write_library(tmp_path / "b", [0], [1.0], 0.1, reference_run=False)
    sets = [tmp_path / "a" / "d_1um2_per_s", tmp_path / "b" / "d_1um2_per_s"]
    with pytest.raises(BagError, match=r"different lengths .*: 400.*: 200"):
        load_episodes(sets)
    cut = load_episodes(sets, n_scans=200)
    assert cut.n_scans == 200 and cut.n_episodes == 2
    with pytest.raises(BagError, match="no such bag directory"):
        load_episodes(tmp_path / "nope")
    with pytest.raises(BagError, match="holds no rosbag2 bag"):
        (tmp_path / "empty").mkdir()
        load_episodes(tmp_path / "empty")


def test_episode_library_command(tmp_path, capsys):
    code = library_main(["--out", str(tmp_path), "--episodes", "2", "--seed-start", "10",
                         "--diffusion-um2-per-s", "0.5", "--duration-s", "0.1"])
    out = capsys.readouterr().out
    assert code == 0
    assert "wrote 2 episode bags" in out and "D = 0.5 um^2/s: 2 episodes" in out
    loaded = load_episodes(tmp_path)
    assert loaded.seeds.tolist() == [10, 11] and loaded.n_scans == 200
    assert library_main(["--out", str(tmp_path), "--episodes", "0"]) == 2


def test_default_config_matches_episode_config():
    assert library_config(1.0, 9.0) == EpisodeConfig(duration_s=9.0)


def test_rate_comes_from_the_scans_not_the_wall_clock(tmp_path, store):
    """A real-time run too slow for its rate stamps scans further apart than the period;
    the trajectory is still sampled at the nominal rate, which the scans' dwell time gives."""
    from dh_tracker_bag.core import BagWriter

    write_episode_bag(tmp_path / "lockstep", seed=2, config=library_config(1.0, DURATION_S))
    with BagReader(tmp_path / "lockstep") as src, \
            BagWriter(tmp_path / "slow", typestore=store) as dst:
        channels = {t.topic: dst.add_topic(t.topic, t.msgtype, qos=list(t.qos))
                    for t in src.topics()}
        for m in src.messages():
            msg = src.decode(m)
            ns = 4 * (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)  # 4x slower
            msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 10**9, ns % 10**9
            dst.write(channels[m.topic], 4 * m.timestamp_ns + 1_700_000_000 * 10**9,
                      store.serialize_cdr(msg, m.msgtype))
    slow, fast = load_episodes(tmp_path / "slow"), load_episodes(tmp_path / "lockstep")
    assert slow.rate_hz == fast.rate_hz == 2000.0
    np.testing.assert_array_equal(slow.trajectories_nm, fast.trajectories_nm)


def test_a_recording_that_joined_the_episode_late_is_loaded_with_a_warning(tmp_path):
    """A live recording started mid-episode has the START event (latched, transient local)
    but not the first scans: load_episodes says so, naming the bag, instead of passing the
    partial trajectory off as the seed's episode."""
    from dh_tracker_bag.core import BagWriter
    from dh_tracker_tuning.episode_bags import RecordedEpisodeWarning

    whole, late = tmp_path / "whole", tmp_path / "late"
    write_episode_bag(whole, seed=5, config=library_config(1.0, DURATION_S))
    with BagReader(whole) as reader, BagWriter(late) as writer:
        channels = {t.topic: writer.add_topic(t.topic, t.msgtype, qos=t.qos)
                    for t in reader.topics()}
        start = reader.start_ns
        for m in reader.messages():
            late_join = m.topic != TOPICS["episode_event"]
            if late_join and m.timestamp_ns < start + 50 * 500_000:   # the first 50 scans
                continue
            writer.write(channels[m.topic], m.timestamp_ns, m.data)
    assert len(load_episodes(whole).trajectories_nm[0]) == 400
    with pytest.warns(RecordedEpisodeWarning, match=rf"{late}: episode 0 \(seed 5\) is "
                      r"recorded from scan 50 on"):
        got = load_episodes(late)
    assert got.seeds.tolist() == [5] and got.trajectories_nm.shape[1] == 350

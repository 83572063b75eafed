"""Recorder and player nodes on real DDS: the graph records every message, a killed recorder
leaves a recoverable bag, replayed scans reproduce the commands, playback keeps time."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from bag_helpers import BAG_BIN, BRINGUP_BIN

from dh_tracker_bag.core import BagReader, recover
from dh_tracker_tuning.core.recorded import RecordedEpisodes
from dh_tracker_tuning.episode_bags import (
    TOPICS,
    library_config,
    load_episodes,
    write_episode_bag,
)

pytest.importorskip("rclpy", reason="node tests need rclpy (run via make test)")


def test_graph_record_keeps_every_message_and_splits_episodes(graph_harness, tmp_path):
    g = graph_harness
    bag = tmp_path / "run"
    out = subprocess.run([str(BRINGUP_BIN / "graph"), "--clock-mode", "lockstep",
                          "--duration-s", "0.25", "--episodes", "2", "--seed", "40",
                          "--record", str(bag), "--timeout-s", "150"],
                         env=g.env, capture_output=True, text=True, timeout=200)
    assert out.returncode == 0, out.stderr[-3000:]
    with BagReader(bag) as reader:
        counts = {t.topic: t.count for t in reader.topics()}
        stamps = {topic: {m.data[4:12] for m in reader.messages([topic])}
                  for topic in ("/photon_scan", "/particle/ground_truth", "/stage/command",
                                "/tracker/estimate")}
    # Every scan of both episodes, on every loop topic (a lockstep re-send after a slow
    # answer publishes a scan twice: the recorder keeps that too, so count >= 1000).
    for topic, unique in stamps.items():
        assert len(unique) == 1000 and counts[topic] >= 1000, (topic, counts)
    assert counts["/episode/event"] == 4 and counts["/episode/result"] == 2
    # photon_scan is subscribed last, and the first scan waits for it: from scan 0 on,
    # /clock and every stage state (one per command, plus the initial one) are there too
    assert counts["/clock"] >= 1000 and counts["/stage/state"] >= 1001, counts
    episodes = load_episodes(bag)
    assert episodes.seeds.tolist() == [40, 41] and episodes.n_scans == 500
    assert episodes.sources[1].endswith("run#1")
    want = RecordedEpisodes.simulate([40, 41], 1.0, 500)
    # episode 1 starts wherever the stage was: relative to its first scan centre it is
    # the seed's own Brownian motion (to the nm <-> m rounding on the wire)
    np.testing.assert_allclose(episodes.trajectories_nm, want.trajectories_nm, atol=1e-6)


def test_graph_record_keeps_every_message_from_a_stalled_recorder(graph_harness, tmp_path):
    """The former flaky `/clock 997 >= 1000`: a recorder descheduled for a few ms on a busy
    machine lost /clock samples, whose writer kept only 10 (the loop topics keep 1000) and had
    overwritten them before the reliable repair. Here the recorder is stopped for 60 ms every
    110 ms (SIGSTOP/SIGCONT) all through the episode: every topic must still be complete."""
    g = graph_harness
    bag = tmp_path / "stalled"
    proc = subprocess.Popen([str(BRINGUP_BIN / "graph"), "--duration-s", "1", "--seed", "3",
                             "--record", str(bag), "--timeout-s", "150"], env=g.env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        rec = graph_harness.child_pid(proc.pid, "recorder")
        stalls = 0
        while proc.poll() is None:
            try:
                os.kill(rec, signal.SIGSTOP)
                time.sleep(0.06)
                os.kill(rec, signal.SIGCONT)
            except ProcessLookupError:
                break
            stalls += 1
            time.sleep(0.05)
        _, err = proc.communicate(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert stalls >= 5, stalls
    with BagReader(bag) as reader:
        counts = {t.topic: t.count for t in reader.topics()}
    for topic in ("/clock", "/photon_scan", "/particle/ground_truth", "/stage/command",
                  "/tracker/estimate"):
        assert counts[topic] >= 2000, counts
    assert counts["/stage/state"] >= 2001, counts


def test_sigkill_recorder_then_recover_reads_up_to_the_last_chunk(graph_harness, tmp_path):
    g = graph_harness
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common import topics

    pub = g.node.create_publisher(PointStamped, "/counter", topics.LOOP_QOS)
    bag = tmp_path / "killed"
    rec = g.start("recorder", output=str(bag), topics="/counter", chunk_interval_s=0.2,
                  stats_period_s=0.25)
    g.wait_for(lambda: pub.get_subscription_count() > 0, 30, "the recorder to subscribe")
    sent = 0
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        msg = PointStamped()
        msg.point.x = float(sent)
        pub.publish(msg)
        sent += 1
        time.sleep(0.001)
    time.sleep(0.6)                                  # a stats line after the last message
    logged = re.findall(r"(\d+) messages on 1 topics, (\d+) in (\d+) completed chunks",
                        g.log("recorder"))
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    flushed = int(logged[-1][1])
    assert flushed > 0
    result = recover(bag)
    assert result.messages >= flushed
    with BagReader(bag) as reader:
        xs = [reader.decode(m).point.x for m in reader.messages()]
    assert xs == [float(i) for i in range(len(xs))]   # a gap-free prefix of what was sent
    assert len(xs) <= sent


def test_replayed_scans_reproduce_the_recorded_commands(graph_harness, tmp_path):
    """Open loop: the reference run's photon scans, played to a fresh tracker."""
    g = graph_harness
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common import topics

    bag = tmp_path / "episode"
    write_episode_bag(bag, seed=5, config=library_config(1.0, 0.25))
    g.listen(PointStamped, topics.STAGE_COMMAND, topics.LOOP_QOS)
    g.start("tracker")
    g.wait_for(lambda: g.node.count_publishers(topics.STAGE_COMMAND) > 0, 30, "the tracker")
    # delay_s: both ends of a reliable volatile match must be up before the first sample
    g.start("player", bag=str(bag), topics="/photon_scan", rate=2.0, wait_for_subscribers=1,
            delay_s=1.0)
    g.wait_for(lambda: len(g.received(topics.STAGE_COMMAND)) >= 500, 60, "500 commands")
    got = [(m.header.stamp.nanosec, m.point.x, m.point.y, m.point.z)
           for m in g.received(topics.STAGE_COMMAND)]
    with BagReader(bag) as reader:
        want = [(m.header.stamp.nanosec, m.point.x, m.point.y, m.point.z)
                for _, m in reader.read([TOPICS["stage_command"]])[TOPICS["stage_command"]]]
    assert got == want                                # exactly: same floats, same order


# Wall-clock timing, so with the real-time tests, with no second worker beside it: there a
# graph test's processes once took the player's CPU for ~55 ms after its first message
# (messages 1-11 then left together), beyond the 20 ms this test allows.
@pytest.mark.realtime
def test_player_timing_rate_offset_and_remap(graph_harness, tmp_path, store):
    g = graph_harness
    from bag_helpers import point_stamped
    from geometry_msgs.msg import PointStamped

    from dh_tracker_bag.core import BagWriter
    from dh_tracker_common import topics

    bag = tmp_path / "timed"
    period_ns = 10_000_000                            # 100 Hz for 2 s
    with BagWriter(bag, typestore=store) as w:
        c = w.add_topic("/a", "geometry_msgs/msg/PointStamped")
        d = w.add_topic("/b", "geometry_msgs/msg/PointStamped")
        for i in range(200):
            w.write(c, 10**9 + i * period_ns, store.serialize_cdr(point_stamped(store, i),
                                                                  "geometry_msgs/msg/PointStamped"))
            w.write(d, 10**9 + i * period_ns, store.serialize_cdr(point_stamped(store, -i),
                                                                  "geometry_msgs/msg/PointStamped"))
    # The player's schedule is read from each message's source timestamp (when the
    # player's writer sent it), not from when this busy test process got round to it:
    # under load its executor thread fell 25 ms behind and caught up again, and that
    # was measured as the player's error.
    from dh_tracker_common.view import Tap
    tap = Tap(g.node)
    tap.subscribe(PointStamped, "/replayed", qos=topics.LOOP_QOS)
    g.listen(PointStamped, "/b", topics.LOOP_QOS)
    g.start("player", bag=str(bag), topics="/a", remap="/a:=/replayed", rate=2.0,
            start_offset_s=0.5, wait_for_subscribers=1, delay_s=1.0)
    arrivals: list[tuple[float, float]] = []

    def taken() -> int:
        arrivals.extend((sent * 1e-9, m.point.x)
                        for m, sent in tap.take_timed("/replayed", stamp="source_timestamp"))
        return len(arrivals)

    g.wait_for(lambda: taken() >= 150, 30, "150 replayed messages")
    time.sleep(0.3)
    taken()
    tap.destroy()
    xs = [x for _, x in arrivals]
    assert xs == [float(i) for i in range(50, 200)]   # offset 0.5 s skips 50; /a only
    assert g.received("/b") == []                     # not selected
    t = np.array([a for a, _ in arrivals])
    want = (np.arange(150) * period_ns * 1e-9) / 2.0   # rate 2
    # The schedule's anchor (when the player meant to send the first message) is not on
    # the wire: it is estimated as the median offset, not taken from the first message,
    # whose own lateness (a new writer's first send took 10 ms on a loaded machine) would
    # otherwise shift every other message by as much.
    offset = t - want
    error = offset - np.median(offset)
    # stated tolerance (docs/bags.md): within 20 ms of schedule on a loaded 2-core machine
    assert np.median(np.abs(error)) < 0.005 and np.abs(error).max() < 0.02, error
    assert os.path.exists(bag / "metadata.yaml")


def test_episode_bag_topics_and_qos_are_the_graphs():
    """episode_bags mirrors dh_tracker_common.topics without importing rclpy: keep them equal."""
    from dh_tracker_bag.ros_qos import to_bag_qos
    from dh_tracker_common import topics
    from dh_tracker_tuning import episode_bags

    names = {"photon_scan": topics.PHOTON_SCAN, "stage_command": topics.STAGE_COMMAND,
             "stage_state": topics.STAGE_STATE, "tracker_estimate": topics.TRACKER_ESTIMATE,
             "ground_truth": topics.GROUND_TRUTH, "episode_event": topics.EPISODE_EVENT,
             "episode_result": topics.EPISODE_RESULT}
    assert episode_bags.TOPICS == {k: "/" + v for k, v in names.items()}
    qos = {"photon_scan": topics.LOOP_QOS, "stage_state": topics.STATE_PUBLISHER_QOS,
           "episode_event": topics.EVENTS_QOS}
    for key, profile in qos.items():
        mine, graph = episode_bags._QOS[key], to_bag_qos(profile)
        assert (mine.history, mine.depth, mine.reliability, mine.durability) == \
            (graph.history, graph.depth, graph.reliability, graph.durability), key


def test_record_a_replay_misses_none_of_the_first_messages(graph_harness, tmp_path):
    """`record -o copy` first, then `play SRC --wait-for-subscribers 1`: the player starts
    only once the recorder has subscribed every played topic. Without the wait the copy
    missed each topic's first messages (those published before the recorder discovered the
    player's new publishers: 210-240 per loop topic at rate 2 here, 22-27 at rate 0.5 in the
    issue)."""
    from dh_tracker_bag.core import BagReader as Reader
    from dh_tracker_tuning.episode_bags import library_config, write_episode_bag

    g = graph_harness
    src, copy = tmp_path / "src", tmp_path / "copy"
    write_episode_bag(src, seed=7, config=library_config(1.0, 0.5))
    bag_bin = BAG_BIN
    rec = subprocess.Popen([str(bag_bin / "record"), "-o", str(copy)], env=g.env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        play = subprocess.run([str(bag_bin / "play"), str(src), "--rate", "2",
                               "--wait-for-subscribers", "1", "--qos-depth", "10000"],
                              env=g.env, capture_output=True, text=True, timeout=120)
        assert play.returncode == 0, play.stderr[-2000:]
    finally:
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=30)
    assert rec.returncode == 0, err[-2000:]
    with Reader(src) as a, Reader(copy) as b:
        # every message of an episode bag starts with a Header: compare stamps, in order
        # (the transport may pad the CDR bytes at the end)
        want = {t.topic: [m.data[4:12] for m in a.messages([t.topic])] for t in a.topics()}
        got = {t.topic: [m.data[4:12] for m in b.messages([t.topic])] for t in b.topics()}
    assert set(got) == set(want)
    for topic, msgs in want.items():
        assert got[topic] == msgs, (topic, len(got[topic]), len(msgs))


def test_realtime_record_holds_every_scan_command_and_state(graph_harness, tmp_path):
    """A real-time episode recorded with ``graph --record``: the bag holds every scan the
    instrument published (its own count: scans in the episode less those it dropped,
    plus the lock-on scans), every command the tracker published and every state the
    stage published (their own counts, logged at exit), and neither the ground truth nor
    the estimates (left out in real time unless ``--record-all``). The episode is shorter
    than the writers' history (1000 samples), so whatever a recorder starved of CPU
    missed is repaired before the instrument exits."""
    from dh_tracker_common.core.cdr import unpack_photon_scan

    g = graph_harness
    bag = tmp_path / "rt"
    out = subprocess.run([str(BRINGUP_BIN / "graph"), "--clock-mode", "realtime",
                          "--duration-s", "0.3", "--seed", "5", "--record", str(bag),
                          "--timeout-s", "150"],
                         env=g.env, capture_output=True, text=True, timeout=200)
    assert out.returncode == 0, out.stderr[-3000:]
    ended = re.search(r"episode 0 ended after (\d+) scans.*?(\d+) dropped", out.stdout + out.stderr)
    assert ended, (out.stdout + out.stderr)[-3000:]
    n_scans, dropped = int(ended.group(1)), int(ended.group(2))
    with BagReader(bag) as reader:
        scans = [unpack_photon_scan(m.data) for m in reader.messages(["/photon_scan"])]
        commands = [m.data[4:12] for m in reader.messages(["/stage/command"])]
        states = [m.data[4:12] for m in reader.messages(["/stage/state"])]
        recorded = {t.topic for t in reader.topics()}
    indices = [s.scan_index for s in scans]
    # every scan of the episode but the dropped ones, once; scan 0 once per lock-on round
    assert len(set(indices)) == n_scans - dropped, (len(set(indices)), n_scans, dropped)
    assert len(indices) - len(set(indices)) == indices.count(0) - 1 >= 4
    scan_stamps = {(s.sec, s.nanosec) for s in scans}
    command_stamps = {tuple(int.from_bytes(c[i:i + 4], "little", signed=i == 0)
                            for i in (0, 4)) for c in commands}
    # each command answers a recorded scan, each state a recorded command (the stage's
    # first state, published before any command, excepted); the loop's readers keep only
    # the newest message, so not every scan has a command nor every command a state
    assert command_stamps and command_stamps <= scan_stamps
    unanswered = {s for s in states if s not in set(commands)}
    assert len(unanswered) <= 1, len(unanswered)
    log = out.stdout + out.stderr
    published = re.search(r"(\d+) scans answered with a stage/command", log)
    stage_states = re.search(r"(\d+) stage/state messages published", log)
    assert published and stage_states, log[-3000:]
    assert len(commands) == int(published.group(1))
    assert len(states) == int(stage_states.group(1))
    assert {"/photon_scan", "/stage/command", "/stage/state", "/loop/timing"} <= recorded
    assert not recorded & {"/particle/ground_truth", "/tracker/estimate"}, recorded

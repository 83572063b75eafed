"""The node graph on real rclpy + Fast DDS: tracking, determinism, equivalence, contract."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import make_graph, scan_msg
from geometry_msgs.msg import PointStamped

from dh_tracker_bringup.graph_description import LAYOUTS
from dh_tracker_common import topics
from dh_tracker_common.conversions import point_to_nm
from dh_tracker_control.core import estimate, next_command_nm
from dh_tracker_control.core.tracker import ControllerConfig
from dh_tracker_msgs.msg import EpisodeResult, PhotonScan
from dh_tracker_tuning.core import EpisodeConfig, run_episodes

DURATION_S = 1.0

def run_lockstep(graph, seed=0, duration_s=DURATION_S, layout="separate", **instrument):
    start_lockstep(graph, seed, duration_s, layout, **instrument)
    return collect_lockstep(graph, duration_s)


def start_lockstep(graph, seed=0, duration_s=DURATION_S, layout="separate", **instrument):
    """Start a lockstep episode of ``seed`` in ``layout`` (:func:`collect_lockstep` waits
    for it), so that several graphs, each in its own domain, can run at the same time."""
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    # tracker, supervisor and this test subscribe to the scans
    instrument = dict(seed=seed, episode_duration_s=duration_s, min_scan_subscribers=3,
                      **instrument)
    groups = sorted(LAYOUTS[layout], key=lambda g: "instrument" in g)   # instrument last
    for group in groups:
        if len(group) == 1:
            graph.start(group[0], **(instrument if group[0] == "instrument" else {}))
        else:
            graph.start_container(group, instrument=instrument)


def collect_lockstep(graph, duration_s=DURATION_S):
    """The episode result and the scans (index, counts, centres) of a started episode."""
    graph.wait_for(lambda: graph.received(topics.EPISODE_RESULT), 60, "the episode result")
    scans = int(round(duration_s * 2000))
    # The test's own subscriber shares a busy process: allow it to miss a few scans (the
    # graph itself loses none, or the supervisor's result would not match, below).
    graph.wait_for(lambda: len({m.scan_index for m in graph.received(topics.PHOTON_SCAN)})
                   >= 0.9 * scans, 20, "the photon scans")
    graph.wait_for(lambda: True, 0.5, "")
    by_index = {m.scan_index: m for m in graph.received(topics.PHOTON_SCAN)}
    index = np.array(sorted(by_index))
    counts = np.array([list(by_index[k].counts) for k in index])
    centres = np.array([point_to_nm(by_index[k].centre) for k in index])
    return graph.received(topics.EPISODE_RESULT)[0], index, counts, centres

def run_concurrently(tmp_path_factory, runs):
    """Several lockstep episodes at the same time, each in a graph (domain, processes) of
    its own: ``runs`` maps a name to run_lockstep's keyword arguments; the name -> result."""
    graphs = {}
    try:
        for name, kw in runs.items():
            graphs[name] = make_graph(tmp_path_factory.mktemp(name))
            start_lockstep(graphs[name], **kw)
        return {name: collect_lockstep(g, runs[name].get("duration_s", DURATION_S))
                for name, g in graphs.items()}
    finally:
        for g in graphs.values():
            g.close()


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    """Two lockstep episodes of seed 3 (``DURATION_S``, every node its own process) in two
    graphs at the same time, run once for the tests of this module that check different
    things of them: ``first`` and ``second``."""
    return run_concurrently(tmp_path_factory, {"first": dict(seed=3), "second": dict(seed=3)})


@pytest.fixture(scope="module")
def lockstep_run(lockstep_runs):
    return lockstep_runs["first"]


LAYOUT_RUNS = ["sim_hardware", "tracker_apart", "single"]


@pytest.fixture(scope="module")
def layout_runs(tmp_path_factory):
    """A 0.5 s lockstep episode of seed 5 in each layout of ``LAYOUT_RUNS``, all at once."""
    return run_concurrently(tmp_path_factory, {
        layout: dict(seed=5, duration_s=0.5, layout=layout) for layout in LAYOUT_RUNS})


# the tests whose fixtures run several graphs at once share one group: one worker runs
# them one after another (side by side, two of them slowed lockstep to 0.07x real time)
@pytest.mark.xdist_group("several_graphs")
def test_lockstep_graph_tracks_and_equals_the_reference_runner(lockstep_run):
    result, index, counts, centres = lockstep_run
    assert not result.lost and result.tracking_time == pytest.approx(DURATION_S)
    ref = run_episodes(EpisodeConfig(duration_s=DURATION_S), [3], record=True)
    # Counts are integers drawn from the same counter-based streams: identical. Positions
    # cross the wire in metres, so nm -> m -> nm rounds each to ~1 ulp (1e-7 nm).
    np.testing.assert_array_equal(counts, ref.trace.counts[0][index])
    np.testing.assert_allclose(centres, ref.trace.stage_nm[0][index], rtol=0, atol=1e-6)
    assert result.error_xy * 1e9 == pytest.approx(ref.metrics.error_xy_nm[0], rel=1e-9)
    assert result.mean_counts_per_scan == pytest.approx(ref.metrics.mean_counts_per_scan[0])

@pytest.mark.xdist_group("several_graphs")    # as above
@pytest.mark.parametrize("layout", LAYOUT_RUNS)
def test_every_layout_runs_the_same_lockstep_episode(layout_runs, layout):
    """Nodes sharing a process (a container) still exchange every message over their topics:
    the episode is the reference runner's, count for count."""
    result, index, counts, centres = layout_runs[layout]
    assert not result.lost and result.tracking_time == pytest.approx(0.5)
    ref = run_episodes(EpisodeConfig(duration_s=0.5), [5], record=True)
    np.testing.assert_array_equal(counts, ref.trace.counts[0][index])
    np.testing.assert_allclose(centres, ref.trace.stage_nm[0][index], rtol=0, atol=1e-6)
    assert result.error_xy * 1e9 == pytest.approx(ref.metrics.error_xy_nm[0], rel=1e-9)


def test_container_refuses_unknown_nodes(graph):
    proc = graph.start_container(("instrument", "camera"))
    assert proc.wait(20) == 2
    assert "camera" in graph.log("instrument+camera")


@pytest.mark.xdist_group("several_graphs")
def test_same_seed_same_episode_in_two_graph_runs(lockstep_runs):
    """A second graph (new processes, another domain) runs seed 3 again: the same scans."""
    _, index_a, counts_a, centres_a = lockstep_runs["first"]
    _, index_b, counts_b, centres_b = lockstep_runs["second"]
    common, ia, ib = np.intersect1d(index_a, index_b, return_indices=True)
    assert common.size >= 0.9 * DURATION_S * 2000
    np.testing.assert_array_equal(counts_a[ia], counts_b[ib])
    np.testing.assert_array_equal(centres_a[ia], centres_b[ib])

def test_tracker_answers_scripted_scans_and_drops_malformed_ones(graph):
    graph.listen(PointStamped, topics.STAGE_COMMAND, topics.LOOP_QOS)
    graph.start("tracker")
    pub = graph.node.create_publisher(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    graph.wait_for(lambda: graph.answering(pub, topics.STAGE_COMMAND), 20,
                   "the tracker to subscribe and its commands to match")
    rng = np.random.default_rng(5)
    good = [scan_msg(i, rng.poisson(3.0, 15).tolist(), centre_m=(1e-7 * i, -2e-7, 3e-7))
            for i in range(5)]
    bad = [
        scan_msg(100, [1, 2, 3], angles=[0.0, 1.0]),                  # length mismatch
        scan_msg(101, [1, 2]),                                        # too few points
        scan_msg(102, [1] * 15, centre_m=(math.nan, 0.0, 0.0)),       # NaN centre
        scan_msg(103, [1] * 15, radius_m=0.0),                        # zero radius
        scan_msg(104, [1] * 15, angles=[math.nan] * 15),              # NaN angles
    ]
    for msg in bad[:3] + good[:2] + bad[3:] + good[2:]:
        pub.publish(msg)
    graph.wait_for(lambda: len(graph.received(topics.STAGE_COMMAND)) >= len(good), 10,
                   "commands for the good scans")
    commands = graph.received(topics.STAGE_COMMAND)
    assert [c.header.stamp.sec for c in commands] == [m.scan_index for m in good]
    config = ControllerConfig()
    for msg, cmd in zip(good, commands, strict=True):
        est = estimate(np.array(msg.counts), np.array(msg.angles))
        expected = next_command_nm(point_to_nm(msg.centre), est, config)
        np.testing.assert_allclose(point_to_nm(cmd.point), expected, rtol=1e-12, atol=1e-6)
    assert graph.procs["tracker"].poll() is None, "tracker died on malformed input"
    log = graph.log("tracker")
    assert "dropping malformed photon scan 100: 2 angles for 3 counts" in log
    assert "dropping malformed photon scan" in log

def test_bad_parameters_are_refused(graph):
    proc = graph.start("tracker", k1_nm_per_count=-1.0)
    assert proc.wait(20) != 0
    assert "k1_nm_per_count" in graph.log("tracker")
    proc = graph.start("instrument", n_points=2)
    assert proc.wait(20) != 0
    assert "n_points" in graph.log("instrument")
    proc = graph.start("instrument", clock_mode="sometimes")
    assert proc.wait(20) != 0
    assert "clock_mode = 'sometimes'" in graph.log("instrument")
    # a list of integers: each element in range, and the misses to replay are lockstep's
    proc = graph.start("instrument", hold_scans=[3, 0])
    assert proc.wait(20) != 0
    assert "hold_scans = [3, 0] is invalid; expected a list of integers in [1, " \
        in graph.log("instrument")
    proc = graph.start("instrument", clock_mode="realtime", hold_scans=[3])
    assert proc.wait(20) != 0
    assert "hold_scans = [3] is a lockstep parameter" in graph.log("instrument")
    assert "Traceback" not in graph.log("instrument")

def test_runtime_parameter_change_is_validated(graph):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    graph.start("tracker")
    client = graph.node.create_client(SetParameters, "/tracker/set_parameters")
    assert client.wait_for_service(timeout_sec=20)

    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(req)
        graph.wait_for(future.done, 10, "set_parameters")
        return future.result().results[0]

    refused = set_param("xy_error_sign", 0)
    assert not refused.successful and "xy_error_sign = 0" in refused.reason
    out_of_range = set_param("k3_nm_per_rad", -5.0)
    assert not out_of_range.successful
    assert set_param("k3_nm_per_rad", 80.0).successful

def test_restarted_tracker_reacquires_and_episode_is_unchanged(graph):
    graph.listen(EpisodeResult, topics.EPISODE_RESULT, topics.EVENTS_QOS)
    graph.listen(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
    # the tracker in a process of its own, the rest in one (the tracker_apart layout)
    graph.start("tracker")
    graph.start_container(("stage", "supervisor", "instrument"),
                          instrument=dict(seed=21, episode_duration_s=1.0,
                                          resend_timeout_s=0.2, min_scan_subscribers=3))
    graph.wait_for(lambda: len(graph.received(topics.PHOTON_SCAN)) > 500, 30, "500 scans")
    graph.procs["tracker"].kill()
    graph.procs["tracker"].wait()
    stalled = len(graph.received(topics.PHOTON_SCAN))
    graph.start("tracker")
    graph.wait_for(lambda: graph.received(topics.EPISODE_RESULT), 60, "the episode result")
    result = graph.received(topics.EPISODE_RESULT)[0]
    assert stalled < 2000
    assert not result.lost and result.tracking_time == pytest.approx(1.0)
    # Lockstep stops the clock while the tracker is away; the tracker keeps no state, so
    # the episode is the uninterrupted one.
    ref = run_episodes(EpisodeConfig(duration_s=1.0), [21])
    assert result.error_xy * 1e9 == pytest.approx(ref.metrics.error_xy_nm[0], rel=1e-9)


def test_layouts_place_every_node_once_and_leave_out_hardware_on_request():
    from dh_tracker_bringup.graph import process_command
    from dh_tracker_bringup.graph_description import GRAPH, processes

    names = sorted(spec.name for spec in GRAPH)
    for layout in LAYOUTS:
        procs = processes(layout)
        assert sorted(n.name for p in procs for n in p.nodes) == names
        real = processes(layout, sim_hardware=False)
        assert sorted(n.name for p in real for n in p.nodes) == ["supervisor", "tracker"]
    single = processes("single")[0]
    cmd = process_command(single, ["a.yaml"])
    assert cmd[-7:] == ["instrument", "stage", "tracker", "supervisor", "--ros-args",
                        "--params-file", "a.yaml"]
    assert "__node:=" not in " ".join(cmd)          # each node keeps its own name
    supervisor = next(p for p in processes("separate") if p.name == "supervisor")
    assert process_command(supervisor, [])[:3] == ["nice", "-n", "10"]
    assert process_command(supervisor, [], nice=False)[0].endswith("supervisor")
    with pytest.raises(ValueError, match="layout = 'stacked'"):
        processes("stacked")


def test_record_subscribes_photon_scan_last_and_leaves_out_the_per_scan_extras_in_real_time():
    from dh_tracker_bringup.graph import recorder_overrides

    lock = recorder_overrides("/b", "lockstep")
    assert lock["subscribe_last"] == "/photon_scan" and "exclude_topics" not in lock
    assert {"/clock", "/particle/ground_truth", "/tracker/estimate", "/stage/state"} <= set(
        lock["subscribe_last_after"].split(","))
    real = recorder_overrides("/b", "realtime")
    excluded = real["exclude_topics"].split(",")
    assert {"/particle/ground_truth", "/tracker/estimate", "/rosout"} <= set(excluded)
    waits = real["subscribe_last_after"].split(",")
    assert not set(waits) & set(excluded) and "/clock" not in waits and "/stage/state" in waits
    everything = recorder_overrides("/b", "realtime", record_all=True)
    assert "exclude_topics" not in everything
    hardware = recorder_overrides("/b", "realtime", sim_hardware=False)
    assert hardware["subscribe_last_after"].split(",") == ["/stage/command", "/episode/result"]

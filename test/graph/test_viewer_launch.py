"""The live view in the launch file and the graph description: viewer:=true and
foxglove_port:=PORT start the processes `graph --viewer --foxglove PORT` starts, off the
loop (normal scheduling, nice 10), and the instrument still waits for the tracker and the
supervisor (its min_scan_subscribers counts the viewers' photon_scan subscriptions)."""

from __future__ import annotations

import pytest
import yaml
from test_launch_file import _launch, launch_stubs  # noqa: F401  (the fixture)

from dh_tracker_bringup import graph
from dh_tracker_bringup.graph_description import (
    FOXGLOVE,
    ProcessSpec,
    check_graph_params,
    params_files,
    process_env,
    viewer_processes,
    viewer_scan_subscribers,
)


def test_without_the_viewer_argument_no_viewer_starts(launch_stubs):  # noqa: F811
    started = {n.kwargs["executable"] for n in _launch({})}
    assert not started & {"tracker_viewer", "sim_viewer", "foxglove"}


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_viewer_and_foxglove_start_off_the_loop(launch_stubs, mode):  # noqa: F811
    nodes = _launch({"clock_mode": mode, "foxglove_port": "8799"})
    by_exe = {n.kwargs["executable"]: n for n in nodes}
    assert {"tracker_viewer", "sim_viewer", "foxglove"} <= set(by_exe)
    plain = {n.kwargs["executable"]: n for n in _launch({"clock_mode": mode})}
    extra = by_exe["tracker"].kwargs["parameters"][-1]
    # the loop's processes get the same params files as without the viewer, and one more
    assert by_exe["tracker"].kwargs["parameters"] == plain["tracker"].kwargs["parameters"] \
        + [extra]
    overrides = yaml.safe_load(open(extra))
    # photon_scan's readers: the tracker, in lockstep the supervisor (in real time it reads
    # loop/timing), and the two viewers
    readers = {"lockstep": 2, "realtime": 1}[mode] + 2
    assert overrides["instrument"]["ros__parameters"]["min_scan_subscribers"] == readers
    assert overrides["foxglove"]["ros__parameters"]["port"] == 8799
    files = plain["tracker"].kwargs["parameters"] + [extra]
    for proc in viewer_processes() + [ProcessSpec((FOXGLOVE,))]:
        node = by_exe[proc.executable]
        assert node.kwargs["prefix"] == "nice -n 10"
        assert node.kwargs["additional_env"] == {"DH_TRACKER_REALTIME_PRIORITY": "0"}
        assert node.kwargs["additional_env"] == process_env(proc, 80)
        assert node.kwargs["parameters"] == files
        assert node.kwargs["name"] == proc.remap_node_name
    assert graph.process_command(viewer_processes()[0], files)[:3] == ["nice", "-n", "10"]


def test_the_tracker_viewer_alone_without_sim_hardware(launch_stubs):  # noqa: F811
    nodes = _launch({"use_sim_hardware": "false", "viewer": "true"})
    started = {n.kwargs["executable"] for n in nodes}
    assert "tracker_viewer" in started and "sim_viewer" not in started
    assert viewer_scan_subscribers(False) == 1


def test_a_bad_foxglove_port_is_one_line(launch_stubs):  # noqa: F811
    with pytest.raises(RuntimeError, match="foxglove_port = 'x'; expected a port"):
        _launch({"foxglove_port": "x"})


def test_a_misspelled_viewer_parameter_is_refused(tmp_path):
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("tracker_viewer:\n  ros__parameters:\n    display_rate_hs: 10.0\n")
    specs = [n for p in viewer_processes() for n in p.nodes]
    problem = check_graph_params(params_files("lockstep") + [str(wrong)], specs)
    assert problem and "did you mean display_rate_hz" in problem

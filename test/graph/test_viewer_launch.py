"""The live view in the launch file and the graph description: viewer:=true and
foxglove_port:=PORT start the processes `graph --viewer --foxglove PORT` starts, off the
loop (normal scheduling, nice 10), and the instrument still waits for the tracker and the
supervisor (its min_scan_subscribers and min_timing_subscribers count the viewers' readers
of photon_scan and loop/timing)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from test_launch_file import _launch, launch_stubs  # noqa: F401  (the fixture)

from dh_tracker_bringup import graph
from dh_tracker_bringup.graph_description import (
    FOXGLOVE,
    ProcessSpec,
    check_graph_params,
    instrument_waits,
    params_files,
    process_env,
    viewer_processes,
)
from dh_tracker_sim.instrument_node import INSTRUMENT_PARAMS

ROOT = Path(__file__).resolve().parents[2]
INSTRUMENT_DEFAULTS = {p.name: p.default for p in INSTRUMENT_PARAMS}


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
    # photon_scan's readers from scan 0: the tracker and the tracker_viewer, in lockstep
    # also the supervisor and the sim_viewer; loop/timing's (in real time): the supervisor
    # and the sim_viewer
    waits = {"lockstep": {"min_scan_subscribers": 4, "min_timing_subscribers": 0},
             "realtime": {"min_scan_subscribers": 2, "min_timing_subscribers": 2}}[mode]
    assert overrides["instrument"]["ros__parameters"] == waits
    assert overrides["foxglove"]["ros__parameters"]["port"] == 8799
    files = plain["tracker"].kwargs["parameters"] + [extra]
    for proc in viewer_processes() + [ProcessSpec((FOXGLOVE,))]:
        node = by_exe[proc.executable]
        assert node.kwargs["prefix"] == "nice -n 10"
        assert node.kwargs["additional_env"]["DH_TRACKER_REALTIME_PRIORITY"] == "0"
        assert node.kwargs["additional_env"] == process_env(proc, 80)
        assert node.kwargs["parameters"] == files
        assert node.kwargs["name"] == proc.remap_node_name
    assert graph.process_command(viewer_processes()[0], files)[:3] == ["nice", "-n", "10"]


def test_the_tracker_viewer_alone_without_sim_hardware(launch_stubs):  # noqa: F811
    nodes = _launch({"use_sim_hardware": "false", "viewer": "true"})
    started = {n.kwargs["executable"] for n in nodes}
    assert "tracker_viewer" in started and "sim_viewer" not in started


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_instrument_waits_for_every_reader_of_scan_0(mode):
    # without a recorder or a viewer: what the mode's params files say
    files = {}
    for path in params_files(mode, str(ROOT / "config")):
        files.update(yaml.safe_load(open(path))["instrument"]["ros__parameters"])
    plain = instrument_waits(mode)
    assert plain == {k: files.get(k, INSTRUMENT_DEFAULTS[k]) for k in plain}
    more = instrument_waits(mode, recorder=True, viewers=True)
    # the recorder and the tracker_viewer read photon_scan; the sim_viewer reads photon_scan
    # in lockstep and loop/timing in real time
    lockstep = mode == "lockstep"
    assert more == {"min_scan_subscribers": plain["min_scan_subscribers"] + 2 + lockstep,
                    "min_timing_subscribers": plain["min_timing_subscribers"] + (not lockstep)}
    # without the simulated hardware there is no sim_viewer
    assert instrument_waits(mode, viewers=True, sim_hardware=False)["min_timing_subscribers"] \
        == plain["min_timing_subscribers"]


def test_a_bad_foxglove_port_is_one_line(launch_stubs):  # noqa: F811
    with pytest.raises(RuntimeError, match="foxglove_port = 'x'; expected a port"):
        _launch({"foxglove_port": "x"})


def test_a_misspelled_viewer_parameter_is_refused(tmp_path):
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("tracker_viewer:\n  ros__parameters:\n    display_rate_hs: 10.0\n")
    specs = [n for p in viewer_processes() for n in p.nodes]
    problem = check_graph_params(params_files("lockstep") + [str(wrong)], specs)
    assert problem and "did you mean display_rate_hz" in problem

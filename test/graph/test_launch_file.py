"""The launch file without `launch`: the wheels have no launch/launch_ros, so this test
executes tracker.launch.py against minimal stand-ins of the few launch APIs it uses and
checks that it starts exactly the processes the `graph` command starts, with the same
executables, arguments, params files (in load order) and niceness, and that it shuts the
launch down when the instrument's process exits, as the `graph` command stops.

The stand-ins keep the signatures of ROS 2 Jazzy's launch (ros2/launch, jazzy branch):
``RegisterEventHandler(event_handler)``, ``EmitEvent(*, event)``,
``launch.events.Shutdown(*, reason='reason not given', due_to_sigint=False)``,
``OnProcessExit(*, target_action=None, on_exit)`` whose callable ``on_exit`` gets
``(ProcessExited event, context)``; the event has ``returncode`` and ``action``. A call
that the real API would reject is a TypeError here too."""

from __future__ import annotations

import runpy
import sys
import types
from pathlib import Path

import pytest

from dh_tracker_bringup import graph
from dh_tracker_bringup.graph_description import (
    AUTO_LAYOUT,
    BLAS_THREADS_VARIABLE,
    LAYOUTS,
    loop_delay_scans,
    params_files,
    process_env,
    processes,
    realtime_priority,
    resolve_layout,
    selection_files,
    tuned_params_file,
)

CONFIG = Path(__file__).resolve().parents[2] / "config"
LAUNCH_FILE = (Path(__file__).resolve().parents[2]
               / "src/dh_tracker_bringup/launch/tracker.launch.py")


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


class _RegisterEventHandler:
    def __init__(self, event_handler):
        self.event_handler = event_handler


class _EmitEvent:
    def __init__(self, *, event, **kwargs):
        self.event = event


class _Shutdown:
    def __init__(self, *, reason="reason not given", due_to_sigint=False):
        self.reason, self.due_to_sigint = reason, due_to_sigint


class _OnProcessExit:
    def __init__(self, *, target_action=None, on_exit, **kwargs):
        self.target_action, self.on_exit = target_action, on_exit


class _ProcessExited:
    def __init__(self, action, returncode):
        self.action, self.returncode = action, returncode


@pytest.fixture
def launch_stubs(monkeypatch):
    """Stand-ins for launch, launch.actions, launch.event_handlers, launch.events,
    launch.substitutions and launch_ros.actions."""
    modules = {
        "launch": {"LaunchDescription": _Recorded},
        "launch.actions": {"DeclareLaunchArgument": _Recorded, "OpaqueFunction": _Recorded,
                           "RegisterEventHandler": _RegisterEventHandler,
                           "EmitEvent": _EmitEvent},
        "launch.event_handlers": {"OnProcessExit": _OnProcessExit},
        "launch.events": {"Shutdown": _Shutdown},
        "launch.substitutions": {"LaunchConfiguration": _LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": _Recorded},
    }
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)


def _launch(arguments: dict[str, str]) -> list[_Recorded]:
    """The Node actions the launch file starts."""
    return [a for a in _launch_all(arguments) if isinstance(a, _Recorded)]


def _launch_all(arguments: dict[str, str]) -> list:
    namespace = runpy.run_path(str(LAUNCH_FILE))
    description = namespace["generate_launch_description"]()
    actions = description.args[0]
    declared = {a.args[0]: a.kwargs["default_value"] for a in actions
                if a.args and isinstance(a.args[0], str)}
    assert set(arguments) <= set(declared), f"undeclared launch arguments {arguments}"
    context = {**declared, **arguments}
    opaque = [a for a in actions if "function" in a.kwargs]
    assert len(opaque) == 1
    return opaque[0].kwargs["function"](context)


def _as_command(node: _Recorded) -> list[str]:
    """The command line launch_ros would build from a Node action."""
    kw = node.kwargs
    prefix = kw["prefix"].split() if kw["prefix"] else []
    exe = [graph.executable_path(types.SimpleNamespace(package=kw["package"],
                                                       executable=kw["executable"]))]
    cmd = prefix + exe + list(kw["arguments"]) + ["--ros-args"]
    if kw["name"]:
        cmd += ["-r", f"__node:={kw['name']}"]
    for f in kw["parameters"]:
        cmd += ["--params-file", f]
    return cmd


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_launch_file_starts_what_the_graph_command_starts(launch_stubs, layout, mode):
    nodes = _launch({"layout": layout, "clock_mode": mode})
    files = params_files(mode) + selection_files(mode, layout)
    priority = realtime_priority(mode)
    expected = [graph.process_command(p, files, nice=priority == 0) for p in processes(layout)]
    assert [_as_command(n) for n in nodes] == expected
    # and the same real-time priority (SCHED_FIFO for the loop's processes in real time)
    assert [n.kwargs["additional_env"] for n in nodes] == [process_env(p, priority)
                                                          for p in processes(layout)]


def test_launch_argument_sets_the_realtime_priority(launch_stubs):
    nodes = _launch({"clock_mode": "realtime", "realtime_priority": "30"})
    by_exe = {n.kwargs["executable"]: n.kwargs["additional_env"] for n in nodes}
    assert by_exe["tracker"]["DH_TRACKER_REALTIME_PRIORITY"] == "30"
    assert by_exe["supervisor"]["DH_TRACKER_REALTIME_PRIORITY"] == "0"
    off = _launch({"clock_mode": "realtime", "realtime_priority": "0"})
    assert {n.kwargs["additional_env"]["DH_TRACKER_REALTIME_PRIORITY"] for n in off} == {"0"}


def test_a_node_process_gets_one_blas_thread_unless_the_environment_sets_it(monkeypatch):
    proc = processes("separate")[0]
    monkeypatch.delenv(BLAS_THREADS_VARIABLE, raising=False)
    assert process_env(proc, 0)[BLAS_THREADS_VARIABLE] == "1"
    monkeypatch.setenv(BLAS_THREADS_VARIABLE, "4")
    assert process_env(proc, 0)[BLAS_THREADS_VARIABLE] == "4"


def test_launch_file_without_sim_hardware_and_with_a_params_file(launch_stubs, tmp_path):
    extra = str(tmp_path / "tuned.yaml")
    (tmp_path / "tuned.yaml").write_text("tracker:\n  ros__parameters:\n    k3_nm_per_rad: 60.0\n")
    nodes = _launch({"use_sim_hardware": "false", "params_file": extra})
    started = {n.kwargs["executable"] for n in nodes}
    assert started == {"tracker", "supervisor"}
    for n in nodes:
        assert n.kwargs["parameters"] == params_files("lockstep") + selection_files(
            "lockstep") + [extra]


def _merged(nodes) -> dict:
    """{node: {parameter: value}} of the params files of the instrument's process, merged
    in load order (a later file wins, as in ROS)."""
    import yaml

    merged: dict = {}
    files = next(n.kwargs["parameters"] for n in nodes if n.kwargs["executable"] == "instrument"
                 or "instrument" in n.kwargs["arguments"])
    for f in files:
        for node, section in (yaml.safe_load(open(f)) or {}).items():
            merged.setdefault(node, {}).update(section.get("ros__parameters", {}))
    return merged


def test_launch_arguments_set_the_loop_delay_estimator_and_tuned_settings(launch_stubs):
    """loop_delay_scans auto: the layout's real-time delay in real time, 0 in lockstep; a
    number overrides; estimator auto: ml in real time, halves in lockstep; D picks the
    tuned settings of the nearest shipped D where they exist."""
    def chosen(args):
        p = _merged(_launch(args))
        return (p["instrument"]["loop_delay_scans"], p["tracker"]["loop_delay_scans"],
                p["tracker"]["estimator"])

    assert chosen({"clock_mode": "lockstep"}) == (0, 0, "halves")
    m = loop_delay_scans("realtime")
    assert chosen({"clock_mode": "realtime"}) == (m, m, "ml")
    assert chosen({"clock_mode": "lockstep", "loop_delay_scans": "3",
                   "estimator": "ml"}) == (3, 3, "ml")
    with pytest.raises(ValueError, match="loop_delay_scans = -1"):
        _launch({"loop_delay_scans": "-1"})
    with pytest.raises(ValueError, match="estimator = 'mle'"):
        _launch({"estimator": "mle"})
    p = _merged(_launch({"clock_mode": "realtime", "diffusion_um2_per_s": "4"}))
    assert p["instrument"]["diffusion_um2_per_s"] == p["tracker"]["ml_diffusion_um2_per_s"] == 4
    tuned = tuned_params_file("ml", m, 4.0, str(CONFIG))
    if tuned is not None:           # the settings tuned at D = 5, with D = 4 itself
        import yaml

        shipped = yaml.safe_load(open(tuned))["instrument"]["ros__parameters"]
        assert p["instrument"]["peak_counts"] == shipped["peak_counts"]


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_default_layout_is_the_clock_modes(launch_stubs, mode):
    """layout auto: the instrument and stage in one process in real time (the shape of a
    hardware deployment), every node in its own in lockstep; as the graph command."""
    assert AUTO_LAYOUT == {"realtime": "sim_hardware", "lockstep": "separate"}
    nodes = _launch({"clock_mode": mode})
    assert [_as_command(n) for n in nodes] == [_as_command(n) for n in _launch(
        {"clock_mode": mode, "layout": AUTO_LAYOUT[mode]})]
    assert resolve_layout(mode, "single") == "single"
    args = graph._parse(["--clock-mode", mode])
    assert resolve_layout(args.clock_mode, args.layout) == AUTO_LAYOUT[mode]


def test_launch_file_rejects_an_unknown_layout(launch_stubs):
    with pytest.raises(ValueError, match="layout = 'nope'"):
        _launch({"layout": "nope"})


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_the_launch_shuts_down_when_the_instrument_process_exits(launch_stubs, layout):
    actions = _launch_all({"layout": layout})
    nodes = [a for a in actions if isinstance(a, _Recorded)]
    handlers = [a.event_handler for a in actions if isinstance(a, _RegisterEventHandler)]
    with_instrument = [n for n, p in zip(nodes, processes(layout), strict=True)
                       if any(s.name == "instrument" for s in p.nodes)]
    assert len(handlers) == 1 and isinstance(handlers[0], _OnProcessExit)
    assert handlers[0].target_action is with_instrument[0]
    for code, reason in ((0, "finished its episodes"), (1, "exited with code 1")):
        emitted = handlers[0].on_exit(_ProcessExited(with_instrument[0], code), {})
        assert len(emitted) == 1 and isinstance(emitted[0], _EmitEvent)
        assert isinstance(emitted[0].event, _Shutdown) and reason in emitted[0].event.reason


def test_without_sim_hardware_nothing_ends_the_launch(launch_stubs):
    actions = _launch_all({"use_sim_hardware": "false"})
    assert not [a for a in actions if isinstance(a, _RegisterEventHandler)]


def test_the_launch_file_checks_the_params_files(launch_stubs, tmp_path):
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("tracker:\n  ros__parameters:\n    k3_nm_per_rd: 60.0\n")
    with pytest.raises(RuntimeError, match="did you mean k3_nm_per_rad"):
        _launch({"params_file": str(wrong)})
    wrong.write_text("tracker: [\n")
    with pytest.raises(RuntimeError, match=f"invalid params file: {wrong}:2"):
        _launch({"params_file": str(wrong)})


def test_tuned_settings_files_are_valid_params_files_for_the_graph(tmp_path):
    """evaluate's results become params files every graph node accepts, one per (estimator,
    D); the shipped ones too."""
    from dh_tracker_bringup.graph_description import GRAPH, check_graph_params
    from dh_tracker_tuning.evaluation.tuned_configs import main as write_tuned

    results = CONFIG.parent / "docs/reproduction/medium/results.json"
    assert write_tuned([str(results), str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("*.yaml")) + sorted((CONFIG / "tuned").glob("*.yaml"))
    assert len(files) >= 20
    for f in files:
        assert check_graph_params(params_files("realtime", str(CONFIG)) + [str(f)], GRAPH) \
            is None, f
    assert write_tuned([str(tmp_path / "missing.json"), str(tmp_path)]) == 2


def test_tuned_settings_say_whether_evaluate_tuned_theta_or_was_given_it(tmp_path):
    """A results.json of ``evaluate --params-file`` evaluated a Theta it was given: the
    params files' headers must not call that Theta tuned by the run."""
    import json

    from dh_tracker_tuning.evaluation.tuned_configs import main as write_tuned

    data = json.loads((CONFIG.parent / "docs/reproduction/medium/results.json").read_text())
    for given, folder in (("", "tuned"), ("/somewhere/theta.json", "given")):
        data["options"]["params_file"] = given
        results = tmp_path / f"{folder}.json"
        results.write_text(json.dumps(data))
        assert write_tuned([str(results), str(tmp_path / folder)]) == 0
        headers = {f.read_text().splitlines()[0] for f in (tmp_path / folder).glob("*.yaml")}
        assert headers
        for header in headers:
            assert ("tuned by evaluate (budget" in header) == (not given), header
            assert ("given to evaluate (--params-file theta.json;" in header) == bool(given)

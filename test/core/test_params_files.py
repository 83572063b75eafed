"""dh_tracker_common.core.params_files without ROS: rcl's params-file layout, one-line
errors with file and line, a node's own overrides, the closest declared name."""

from __future__ import annotations

import pytest

from dh_tracker_common.core.params_files import (
    ParamsFileError,
    node_scoped_args,
    own_overrides,
    params_files_in_args,
    read_params_file,
    suggestion,
    unknown_overrides_message,
)


def _file(tmp_path, text, name="p.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_sections_nested_names_and_namespaces(tmp_path):
    f = read_params_file(_file(tmp_path, """
/**:
  ros__parameters:
    rate_hz: 2000.0
instrument:
  ros__parameters:
    n_points: 20
    qos:
      depth: 5
ns:
  tracker:
    ros__parameters:
      gains: [1.0, 2.0]
"""))
    assert set(f.sections) == {"/**", "/instrument", "/ns/tracker"}
    assert f.sections["/instrument"]["qos.depth"].value == 5
    assert f.sections["/instrument"]["n_points"].where.endswith("p.yaml:7")
    assert f.sections["/ns/tracker"]["gains"].value == [1.0, 2.0]
    own = own_overrides([f], [], "/instrument")
    assert set(own) == {"n_points", "qos.depth"}          # not the /** entries
    assert set(own_overrides([f], [], "/ns/tracker")) == {"gains"}


@pytest.mark.parametrize("text, where, problem", [
    ("a:\n  ros__parameters:\n    x: [1, 2\n", ":4:1:", "YAML syntax error"),
    ("a:\n  ros__parameters:\n    x: 1\n   y: 2\n", ":4:", "YAML syntax error"),
    ("a:\n  x: 1\n", ":2:6:", "node /a/x has no 'ros__parameters:' section"),
    ("ros__parameters:\n  x: 1\n", ":1:1:", "must be under a node name"),
    ("a:\n  ros__parameters:\n    x: [1, b]\n", ":3:8:", "the list mixes int, str"),
    ("a:\n  ros__parameters:\n    x: [1.0, 2]\n", ":3:8:", "mixes float, int; expected one "
     "type (write 2.0"),
    ("a:\n  ros__parameters:\n    x:\n", ":3:", "parameter x has no value"),
    ("- 1\n- 2\n", ":1:1:", "expected a mapping of node names"),
    ("", "", "the params file is empty"),
])
def test_a_broken_file_is_one_line_with_file_and_line(tmp_path, text, where, problem):
    path = _file(tmp_path, text)
    with pytest.raises(ParamsFileError) as info:
        read_params_file(path)
    message = str(info.value)
    assert message.startswith(f"{path}{where}") and problem in message, message
    assert "\n" not in message


def test_a_missing_file(tmp_path):
    with pytest.raises(ParamsFileError, match=r"params file .*nope.yaml: No such file"):
        read_params_file(tmp_path / "nope.yaml")


def test_arguments_and_suggestions():
    argv = ["exe", "x", "--ros-args", "--params-file", "a.yaml", "-p", "instrument:n:=3",
            "-p", "global:=1", "--", "--params-file", "not_ros.yaml"]
    assert params_files_in_args(argv) == ["a.yaml"]
    assert node_scoped_args(argv) == [("instrument", "n", "instrument:n:=3")]
    assert suggestion("scan_radus_nm", ["scan_radius_nm", "seed"]) == \
        "; did you mean scan_radius_nm?"
    assert suggestion("zzz", ["scan_radius_nm"]) == ""
    own = own_overrides([], argv, "/instrument")
    message = unknown_overrides_message("instrument", own, ["n_points"])
    assert message == ("instrument does not declare parameter 'n' (-p instrument:n:=3); "
                       "rcl would ignore it silently, so the node does not start")
    assert unknown_overrides_message("instrument", own, ["n"]) is None

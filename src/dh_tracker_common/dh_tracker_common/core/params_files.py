"""Params files checked before anything starts, and overrides a node does not declare.

Pure Python (PyYAML, difflib; no rclpy), so the ``graph`` and ``tune`` commands, the
launch file and every node's runner use the same checks:

* :func:`read_params_file` parses a ROS 2 params file and raises :class:`ParamsFileError`
  (a :class:`ConfigError`) with one line, ``FILE:LINE:COLUMN: what is wrong``, for a YAML
  syntax error or a layout rcl's parser refuses (no ``ros__parameters``, a mixed-type or
  nested list, ...), instead of rcl's ``RCLInvalidROSArgsError`` traceback.
* :func:`own_overrides` lists what a node's *own* section (``instrument:`` or
  ``/instrument:``, not ``/**``) and node-scoped ``-p instrument:name:=value`` arguments set;
  :func:`unknown_overrides_message` names those the node does not declare, with the closest
  declared name ("did you mean scan_radius_nm?"). rcl ignores such overrides silently, so a
  misspelled name would run with the default: the nodes refuse to start instead
  (:func:`dh_tracker_common.params.check_overrides`). Entries under ``/**`` are shared by
  all nodes and may name parameters only some of them declare, so they are not checked.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .validation import ConfigError

__all__ = ["Override", "ParamsFile", "ParamsFileError", "check_params_files",
           "node_scoped_args", "own_overrides", "params_files_in_args", "read_params_file",
           "suggestion", "unknown_overrides_message"]

PARAMS_KEY = "ros__parameters"


class ParamsFileError(ConfigError):
    """A params file that cannot be read or parsed (the message names file and line)."""


@dataclass(frozen=True)
class Override:
    """One parameter value a params file (or ``-p``) gives a node."""

    name: str
    value: Any
    where: str          # "FILE:LINE" or "-p NODE:NAME:=VALUE"


@dataclass
class ParamsFile:
    """A parsed params file: ``{node section: {parameter: Override}}``."""

    path: str
    sections: dict[str, dict[str, Override]] = field(default_factory=dict)


def _where(path: str, node: Any) -> str:
    return f"{path}:{node.start_mark.line + 1}"


def _fail(path: str, node: Any, problem: str) -> ParamsFileError:
    mark = node.start_mark
    return ParamsFileError(f"{path}:{mark.line + 1}:{mark.column + 1}: {problem}")


def _scalar(path: str, node: Any) -> Any:
    from yaml.constructor import SafeConstructor

    return SafeConstructor().construct_object(node, deep=True)


def _value(path: str, name: str, node: Any) -> Any:
    import yaml

    if isinstance(node, yaml.SequenceNode):
        items = []
        for item in node.value:
            if not isinstance(item, yaml.ScalarNode):
                raise _fail(path, item, f"parameter {name}: a list may hold only plain "
                                        "values (bool, int, float or string)")
            items.append(_scalar(path, item))
        kinds = {type(v) for v in items}
        if len(kinds) > 1:       # rcl refuses [1.0, 2] too: "Sequence should be of same type"
            hint = " (write 2.0, not 2, in a list of floats)" if kinds == {int, float} else ""
            raise _fail(path, node, f"parameter {name}: the list mixes "
                                    f"{', '.join(sorted(k.__name__ for k in kinds))}; "
                                    f"expected one type{hint}")
        if None in items:
            raise _fail(path, node, f"parameter {name}: a list item is empty")
        return items
    value = _scalar(path, node)
    if value is None:
        raise _fail(path, node, f"parameter {name} has no value")
    return value


def _params(path: str, prefix: str, node: Any, out: dict[str, Override]) -> None:
    import yaml

    if not isinstance(node, yaml.MappingNode):
        raise _fail(path, node, f"{PARAMS_KEY} must be a mapping of parameter names to values")
    for key, value in node.value:
        name = f"{prefix}{key.value}"
        if isinstance(value, yaml.MappingNode):     # nested names: a.b.c
            _params(path, name + ".", value, out)
        else:
            out[name] = Override(name, _value(path, name, value), _where(path, key))


def _sections(path: str, prefix: str, node: Any, out: dict[str, dict[str, Override]]) -> None:
    import yaml

    if not isinstance(node, yaml.MappingNode):
        raise _fail(path, node, "expected a mapping of node names to "
                                f"'{PARAMS_KEY}:' sections")
    for key, value in node.value:
        if not isinstance(key, yaml.ScalarNode) or not str(key.value):
            raise _fail(path, key, "expected a node name")
        if key.value == PARAMS_KEY:
            if not prefix:
                raise _fail(path, key, f"'{PARAMS_KEY}:' must be under a node name "
                                       "(e.g. 'instrument:' or '/**:')")
            _params(path, "", value, out.setdefault(prefix, {}))
            continue
        name = str(key.value).strip("/")
        if not isinstance(value, yaml.MappingNode):
            raise _fail(path, value, f"node {prefix}/{name} has no '{PARAMS_KEY}:' "
                                     "section")
        _sections(path, f"{prefix}/{name}", value, out)


def read_params_file(path: str | os.PathLike[str]) -> ParamsFile:
    """Parse a ROS 2 params file.

    Raises:
        ParamsFileError: ``FILE:LINE:COLUMN: problem`` for a YAML error or a layout rcl
            refuses; ``FILE: ...`` for a missing or unreadable file.
    """
    import yaml

    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as error:
        raise ParamsFileError(f"params file {path}: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise ParamsFileError(f"params file {path}: not UTF-8 text ({error.reason})") from None
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else path
        problem = " ".join(p for p in (error.context, error.problem) if p)
        start = error.context_mark
        if start is not None and mark is not None and start.line != mark.line:
            problem += f" (it starts at line {start.line + 1})"
        raise ParamsFileError(f"{where}: YAML syntax error: {problem}") from None
    except yaml.YAMLError as error:
        raise ParamsFileError(f"{path}: YAML error: {error}") from None
    out = ParamsFile(path)
    if root is None:
        raise ParamsFileError(f"{path}: the params file is empty; expected node sections "
                              f"with '{PARAMS_KEY}:'")
    _sections(path, "", root, out.sections)
    return out


def check_params_files(paths: Iterable[str | os.PathLike[str]]) -> list[ParamsFile]:
    """:func:`read_params_file` for each file, in order; raises at the first bad one."""
    return [read_params_file(p) for p in paths]


def params_files_in_args(argv: Sequence[str]) -> list[str]:
    """The ``--params-file FILE`` arguments of the ``--ros-args`` parts of ``argv``."""
    files, ros = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            ros = True
        elif arg == "--":
            ros = False
        elif ros and arg == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def node_scoped_args(argv: Sequence[str]) -> list[tuple[str, str, str]]:
    """``(node, name, argument)`` of every ``-p NODE:NAME:=VALUE`` in ``--ros-args``."""
    out, ros = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            ros = True
        elif arg == "--":
            ros = False
        elif ros and arg in ("-p", "--param") and i + 1 < len(argv):
            item = argv[i + 1]
            lhs = item.split(":=", 1)[0]
            if ":=" in item and ":" in lhs:
                node, name = lhs.rsplit(":", 1)
                out.append((node, name, item))
    return out


def _same_node(section: str, fqn: str) -> bool:
    if "*" in section:
        return False
    return "/" + section.strip("/") == fqn


def own_overrides(files: Iterable[ParamsFile], argv: Sequence[str], fqn: str
                  ) -> dict[str, Override]:
    """What the node ``fqn`` (``/instrument``) is given in its own sections and by
    node-scoped ``-p`` arguments (not ``/**``)."""
    out: dict[str, Override] = {}
    for f in files:
        for section, params in f.sections.items():
            if _same_node(section, fqn):
                out.update(params)
    for node, name, item in node_scoped_args(argv):
        if _same_node(node, fqn):
            out[name] = Override(name, item.split(":=", 1)[1], f"-p {item}")
    return out


def suggestion(name: str, declared: Iterable[str]) -> str:
    """``"; did you mean scan_radius_nm?"`` for the closest declared name, or ``""``."""
    close = difflib.get_close_matches(name, list(declared), n=1, cutoff=0.6)
    return f"; did you mean {close[0]}?" if close else ""


def unknown_overrides_message(node: str, overrides: dict[str, Override],
                              declared: Iterable[str]) -> str | None:
    """One line naming every override ``node`` does not declare (None if there is none)."""
    declared = sorted(declared)
    known = set(declared)
    bad = [o for name, o in overrides.items() if name not in known]
    if not bad:
        return None
    parts = [f"'{o.name}' ({o.where}){suggestion(o.name, declared)}" for o in bad]
    return (f"{node} does not declare parameter{'s' if len(bad) > 1 else ''} "
            f"{', '.join(parts)}; rcl would ignore it silently, so the node does not start")

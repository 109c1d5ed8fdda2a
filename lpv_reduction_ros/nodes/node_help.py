"""``--help`` of the node executables: their parameters, without starting ROS.

Every node declares its parameters in one function (``<Node>.read_parameters(node)``), which the
node's constructor calls on itself. For ``--help`` the same function is called on a
:class:`ParameterRecorder`, which stands in for the node: it records each declaration (name, type,
default, description, range) and hands the default back. No ``rclpy.init``, no DDS participant, no
log directory: ``plant_node --help`` prints and exits 0.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = ["ParameterInfo", "ParameterRecorder", "wants_help", "help_text"]


@dataclass(frozen=True)
class ParameterInfo:
    name: str
    type: str
    default: object
    description: str
    range: str


_TYPE_NAMES = {str: "string", float: "double", int: "integer", bool: "bool"}


class _Value:
    __slots__ = ("value",)

    def __init__(self, value) -> None:
        self.value = value


class ParameterRecorder:
    """Stands in for a Node in a ``read_parameters`` function: records, returns the defaults."""

    def __init__(self) -> None:
        self.parameters: list[ParameterInfo] = []

    def declare_parameter(self, name: str, value, descriptor=None) -> _Value:
        from rclpy.parameter import Parameter

        description = getattr(descriptor, "description", "") or ""
        if isinstance(value, Parameter.Type):
            kind, default, value = value.name.lower(), "unset", None
        else:
            kind, default = _TYPE_NAMES.get(type(value), "string array") if not isinstance(value, list) else "string array", value
        span = ""
        for ranges in (getattr(descriptor, "integer_range", None), getattr(descriptor, "floating_point_range", None)):
            if ranges:
                r = ranges[0]
                span = f"[{r.from_value:g}, {r.to_value:g}]"
        self.parameters.append(ParameterInfo(name=name, type=kind, default=default, description=description, range=span))
        return _Value(value)

    def has_parameter(self, name: str) -> bool:
        return any(p.name == name for p in self.parameters)


def wants_help(args: Sequence[str] | None) -> bool:
    """``-h`` or ``--help`` among the program's own arguments (before ``--ros-args``)."""
    argv = list(sys.argv if args is None else args)[1:]
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    return "-h" in own or "--help" in own


def _format_default(value) -> str:
    if isinstance(value, str):
        return '""' if value == "" else value
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def parameter_lines(declare: Callable) -> list[str]:
    """One line per parameter that ``declare`` (a ``read_parameters`` function) declares."""
    rec = ParameterRecorder()
    declare(rec)
    lines = []
    for p in rec.parameters:
        extra = f", range {p.range}" if p.range else ""
        lines.append(f"  {p.name} ({p.type}, default {_format_default(p.default)}{extra}): {p.description}")
    return lines


def help_text(executable: str, summary: str, declare: Callable, *, sections: dict[str, Callable] | None = None) -> str:
    """The ``--help`` text of ``executable``: usage, ``summary``, its parameters (and other sections')."""
    lines = [f"usage: {executable} [--help] [--ros-args [--params-file FILE ...] [-p NAME:=VALUE ...]]", "",
             summary.strip(), "",
             f"Parameters (section {executable}.ros__parameters of a parameter file, or -p NAME:=VALUE):"]
    lines += parameter_lines(declare)
    for name, fn in (sections or {}).items():
        lines += ["", f"Parameters of {name} (section {name}.ros__parameters, or -p {name}:NAME:=VALUE):"]
        lines += parameter_lines(fn)
    lines += ["", "Environment: ROS_DOMAIN_ID (default 0), ROS_AUTOMATIC_DISCOVERY_RANGE (LOCALHOST keeps the nodes on "
              "this host), ROS_LOG_DIR. Diagnostics: /diagnostics (diagnostic_msgs/DiagnosticArray, about 1 Hz). "
              "Stop with SIGINT or SIGTERM (exit code 0)."]
    return "\n".join(lines) + "\n"

"""ROS parameters declared from a table, as the executables share them (ROS side; no physics).

A table maps ``name -> (default, description, range (low, high) or None, read_only)``; the default's Python type
is the parameter's type. :func:`descriptor` makes the ``ParameterDescriptor`` (ranges for ``ros2 param
describe``), :func:`coerce` checks a value against the table (errors name the parameter, the type and the
range), :func:`unknown_parameters` warns of misspelt names, :func:`table_help` prints the table for ``--help``;
:func:`declare` does all of it for a node.
"""
from __future__ import annotations

import difflib
import math
import textwrap

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

__all__ = ["descriptor", "coerce", "unknown_parameters", "table_help", "declare"]


def descriptor(name: str, default, description: str, limits, read_only: bool) -> ParameterDescriptor:
    """The descriptor of one table entry."""
    d = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if isinstance(default, bool):
        d.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, int):
        d.type = ParameterType.PARAMETER_INTEGER
        if limits:
            d.integer_range = [IntegerRange(from_value=int(limits[0]), to_value=int(limits[1]), step=1)]
    elif isinstance(default, float):
        # `-p rate:=50` is an INTEGER to rcl's YAML parser; a strictly DOUBLE parameter would refuse it.
        # Dynamic typing lets it in, and coerce converts it to float and applies the range (rclpy checks
        # floating_point_range on DOUBLE values only), so the range stays in the descriptor for
        # `ros2 param describe` and is enforced by us for every type.
        d.dynamic_typing = True
        if limits:
            d.floating_point_range = [FloatingPointRange(from_value=float(limits[0]),
                                                         to_value=float(limits[1]), step=0.0)]
    elif isinstance(default, (list, tuple)):
        d.type = ParameterType.PARAMETER_DOUBLE_ARRAY
    else:
        d.type = ParameterType.PARAMETER_STRING
    return d


def coerce(table: dict, name: str, value):
    """``value`` of parameter ``name`` as the type of its default in ``table``, range-checked; ``ValueError``
    names the parameter, the expected type and the allowed range."""
    default, _, limits, _ = table[name]
    rng = f" in [{limits[0]:g}, {limits[1]:g}]" if limits else ""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
        kind = "true or false"
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
        kind = "an integer"
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        kind = "a number"
        value = float(value) if ok else value
    elif isinstance(default, (list, tuple)):
        value = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
        ok = (isinstance(value, list) and len(value) == len(default)
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value))
        kind = f"a list of {len(default)} finite numbers"
        value = [float(v) for v in value] if ok else value
        return _checked(ok, name, kind, "", value)
    else:
        ok = isinstance(value, str)
        kind = "a string"
    return _checked(ok and not (limits and not limits[0] <= value <= limits[1]), name, kind, rng, value)


def _checked(ok: bool, name: str, kind: str, rng: str, value):
    if not ok:
        raise ValueError(f"{name}: must be {kind}{rng} (got {value!r})")
    return value


def unknown_parameters(given, known: dict) -> list[str]:
    """Warnings for parameter names in ``given`` that the node does not have, each naming the nearest
    valid parameter (``scen`` -> ``scene``)."""
    out = []
    for name in sorted(given):
        if name in known or name == "use_sim_time" or name.startswith("qos_overrides."):
            continue
        near = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
        hint = f"did you mean '{near[0]}'?" if near else f"valid parameters: {', '.join(known)}"
        out.append(f"unknown parameter '{name}' ignored; {hint}")
    return out


def table_help(table: dict, command: str) -> str:
    """The parameter table ``COMMAND --help`` prints."""
    lines = [f"parameters ({command} --ros-args -p NAME:=VALUE ... or --params-file FILE):"]
    for name, (default, description, limits, read_only) in table.items():
        rng = f" [{limits[0]:g}, {limits[1]:g}]" if limits else ""
        when = "read-only" if read_only else "settable at run time"
        shown = "''" if default == "" else (str(default).lower() if isinstance(default, bool) else default)
        lines.append(f"  {name:<20} default {shown}{rng}; {when}")
        lines.extend(f"      {chunk}" for chunk in textwrap.wrap(description, 96))
    return "\n".join(lines)


def declare(node, table: dict) -> dict:
    """Declare every parameter of ``table`` on ``node`` and return the checked values by name (``ValueError``
    names a bad one); warns of given names the table lacks. rclpy ignores -p overrides and params-file entries
    for names that were never declared, so a misspelt name would silently keep the default; rclpy keeps the
    overrides it parsed in ``_parameter_overrides`` (all releases since Foxy), without which there is nothing to
    compare with."""
    for name, (default, description, limits, read_only) in table.items():
        node.declare_parameter(name, default, descriptor(name, default, description, limits, read_only))
    values = {name: coerce(table, name, node.get_parameter(name).value) for name in table}
    for warning in unknown_parameters(getattr(node, "_parameter_overrides", {}) or {}, table):
        node.get_logger().warning(warning)
    return values

"""One way to declare a node's parameters: a table of :class:`Param`, turned into descriptors.

A node declares its table once at construction (types and ranges are checked by rclpy against the
descriptors from then on); ``configure`` validates the values as a whole in the node's own config type.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter

__all__ = ["Param", "declare_parameters", "parameter_values"]


@dataclass(frozen=True)
class Param:
    """One parameter: its default, what it means (with its unit), and optional checks.

    ``range`` (lo, hi) becomes a floating-point or integer range by the default's type; ``choices`` are
    listed in the descriptor's constraints; ``read_only`` parameters are fixed at start. An empty tuple or
    list default needs ``array_type`` (``"double"`` or ``"string"``): it is declared uninitialized.
    """

    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    array_type: str | None = None


def _descriptor(p: Param) -> ParameterDescriptor:
    desc = ParameterDescriptor(description=p.description, read_only=p.read_only)
    if p.choices:
        desc.additional_constraints = "one of: " + ", ".join(p.choices)
    if p.range is not None and not isinstance(p.default, bool):
        if isinstance(p.default, int):
            desc.integer_range = [IntegerRange(from_value=int(p.range[0]), to_value=int(p.range[1]), step=1)]
        elif isinstance(p.default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(p.range[0]),
                                                            to_value=float(p.range[1]))]
    if p.array_type is not None:
        desc.type = {"double": ParameterType.PARAMETER_DOUBLE_ARRAY,
                     "string": ParameterType.PARAMETER_STRING_ARRAY}[p.array_type]
    return desc


def _as_param(entry: Param | tuple) -> Param:
    if isinstance(entry, Param):
        return entry
    default, text, *rest = entry
    return Param(default, text, tuple(rest[0]) if rest and rest[0] is not None else None)  # type: ignore[arg-type]


def declare_parameters(node: Any, spec: Mapping[str, Param | tuple]) -> dict[str, Any]:
    """Declare every parameter of ``spec`` on ``node``; returns {name: value}.

    An entry is a :class:`Param` or a ``(default, description[, (lo, hi)])`` tuple.
    """
    values: dict[str, Any] = {}
    for name, entry in spec.items():
        p = _as_param(entry)
        default = p.default
        if isinstance(default, tuple | list) and len(default) == 0:
            if p.array_type is None:
                raise ValueError(f"parameter {name}: an empty array default needs array_type")
            default = Parameter.Type.DOUBLE_ARRAY if p.array_type == "double" else Parameter.Type.STRING_ARRAY
        elif isinstance(default, tuple):
            default = list(default)
        values[name] = node.declare_parameter(name, default, _descriptor(p)).value
    return values


def parameter_values(node: Any, names: Any) -> dict[str, Any]:
    """{name: value} of ``names`` as the node holds them now (None for an uninitialized one)."""
    from rclpy.exceptions import ParameterUninitializedException

    out: dict[str, Any] = {}
    for name in names:
        try:
            out[name] = node.get_parameter(name).value
        except ParameterUninitializedException:
            out[name] = None
    return out

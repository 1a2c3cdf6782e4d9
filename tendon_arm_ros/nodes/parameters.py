"""One parameter style for every node: a table of :class:`NodeParameter` rows, declared
through :func:`declare` with ``ParameterDescriptor`` ranges (docs/design.md §5).

A spec's ``range`` becomes an ``IntegerRange`` or ``FloatingPointRange`` (inclusive), so
rclpy itself refuses an out-of-range value, at start-up and on every set, and
``ros2 param describe`` shows it; ``choices`` go into the descriptor's
``additional_constraints``; ``read_only`` parameters are fixed once the node has
started (structural settings).  Checks that span several parameters, or that a range
cannot express, stay in the node's on-set callback.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


@dataclass(frozen=True)
class NodeParameter:
    """One row of a node's parameter table."""

    name: str
    default: object
    description: str
    range: tuple[float, float] | None = None   # inclusive; a number list: every element
    choices: tuple[str, ...] | None = None     # the accepted values of a string
    read_only: bool = False                    # fixed once the node has started

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices is not None:
            d.additional_constraints = "one of: " + ", ".join(
                repr(c) if c == "" else c for c in self.choices)
        if self.range is not None:
            lo, hi = self.range
            # rclpy enforces a range on scalars only; a number list's range is shown by
            # the descriptor and checked by the node (violation())
            sample = self.default[0] if isinstance(self.default, list) and self.default \
                else self.default
            if isinstance(sample, bool) or not isinstance(sample, (int, float)):
                raise TypeError(f"parameter {self.name}: a range needs a number default, "
                                f"got {self.default!r}")
            if isinstance(sample, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
        return d

    def violation(self, value: object) -> str:
        """'' if ``value`` fits the row's type, range and choices, else why not (for
        checking parameter files without a node)."""
        default = self.default
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, float)
        elif isinstance(default, str):
            ok = isinstance(value, str)
        elif isinstance(default, (list, tuple)):
            kinds = {type(v) for v in default} or {float}
            ok = isinstance(value, list) and all(type(v) in kinds for v in value)
        else:
            ok = False
        if not ok:
            return (f"{self.name}: {value!r} is not of the type of its default "
                    f"{default!r}")
        if self.range is not None:
            lo, hi = self.range
            outside = [v for v in (value if isinstance(value, list) else [value])
                       if not lo <= v <= hi]  # NaN is outside too
            if outside:
                return f"{self.name}: {outside[0]!r} is outside [{lo}, {hi}]"
        if self.choices is not None and value not in self.choices:
            return f"{self.name}: {value!r} is not one of {list(self.choices)}"
        return ""


def table(specs: Iterable[NodeParameter]) -> dict[str, NodeParameter]:
    """The rows by name; a name twice is a programming error."""
    out: dict[str, NodeParameter] = {}
    for spec in specs:
        if spec.name in out:
            raise ValueError(f"parameter {spec.name} is in the table twice")
        out[spec.name] = spec
    return out


def declare(node, specs: Mapping[str, NodeParameter] | Sequence[NodeParameter]) -> None:
    """Declare every row on ``node`` (its default, or the value given at start-up)."""
    rows = specs.values() if isinstance(specs, Mapping) else specs
    for spec in rows:
        node.declare_parameter(spec.name, spec.default, spec.descriptor())


def values(node, specs: Mapping[str, NodeParameter],
           changes: Mapping[str, object] | None = None) -> dict[str, object]:
    """The node's current values of the rows, with ``changes`` (a set being checked)
    applied on top."""
    current = {name: node.get_parameter(name).value for name in specs}
    current.update({k: v for k, v in (changes or {}).items() if k in current})
    return current

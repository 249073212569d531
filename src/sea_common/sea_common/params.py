"""Typed, documented, range-checked ROS parameters, declared and validated in one place per node."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node


class ParameterError(ValueError):
    """A parameter has a bad value; the message names it and says what is allowed."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, unit, description, and what values are valid.

    ``low``/``high`` bound numbers (inclusive); ``choices`` restricts strings.
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    choices: Sequence[str] | None = None

    def descriptor(self) -> ParameterDescriptor:
        unit = f" [{self.unit}]" if self.unit else ""
        allowed = ""
        if self.choices:
            allowed = " One of: " + ", ".join(self.choices) + "."
        desc = ParameterDescriptor(description=f"{self.description}{unit}.{allowed}")
        # Ranges are reported to ROS tools only; validation below is ours, so that
        # a bad value in a YAML file gives one clear message naming the parameter.
        if isinstance(self.default, bool):
            return desc
        if isinstance(self.default, float) and self.low is not None and self.high is not None:
            desc.additional_constraints = f"{self.low} <= {self.name} <= {self.high}"
        elif isinstance(self.default, int) and self.low is not None and self.high is not None:
            desc.additional_constraints = f"{int(self.low)} <= {self.name} <= {int(self.high)}"
        return desc

    def validate(self, value: Any) -> Any:
        """Return the value, converted to the default's type, or raise ParameterError."""
        kind = type(self.default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if kind is bool and not isinstance(value, bool):
            raise ParameterError(f"parameter '{self.name}': expected true/false, got {value!r}")
        if kind is not bool and not isinstance(value, kind):
            raise ParameterError(
                f"parameter '{self.name}': expected {kind.__name__}, got {type(value).__name__} {value!r}"
            )
        if isinstance(value, float) and not math.isfinite(value):
            raise ParameterError(f"parameter '{self.name}': must be finite, got {value!r}")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.low is not None and value < self.low:
                raise ParameterError(
                    f"parameter '{self.name}': {value!r} is below the minimum {self.low} {self.unit}".rstrip()
                )
            if self.high is not None and value > self.high:
                raise ParameterError(
                    f"parameter '{self.name}': {value!r} is above the maximum {self.high} {self.unit}".rstrip()
                )
        if self.choices is not None and value not in self.choices:
            raise ParameterError(
                f"parameter '{self.name}': {value!r} is not one of {', '.join(self.choices)}"
            )
        return value


def floating_range(low: float, high: float) -> FloatingPointRange:
    return FloatingPointRange(from_value=low, to_value=high, step=0.0)


def integer_range(low: int, high: int) -> IntegerRange:
    return IntegerRange(from_value=low, to_value=high, step=1)


def declare_parameters(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on the node and return the validated values by name.

    Raises ParameterError naming the first bad parameter.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
            value = param.value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ParameterError(f"parameter '{spec.name}': {exc}") from exc
        except ParameterUninitializedException as exc:
            raise ParameterError(f"parameter '{spec.name}': no value given") from exc
        values[spec.name] = spec.validate(value)
    return values


def validate_values(specs: Sequence[ParamSpec], values: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a plain mapping (no ROS) against the specs; unknown names are errors."""
    by_name = {s.name: s for s in specs}
    unknown = sorted(set(values) - set(by_name))
    if unknown:
        raise ParameterError(f"parameter '{unknown[0]}': unknown (known: {', '.join(sorted(by_name))})")
    out = {s.name: s.default for s in specs}
    for name, value in values.items():
        out[name] = by_name[name].validate(value)
    return out

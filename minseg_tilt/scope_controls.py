"""What control a parameter gets on the scope page, from its ParameterDescriptor alone."""

import dataclasses
import math
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, ParameterValue

SLIDER_STEPS = 1000  # a double's slider moves in 1/1000 of its range


@dataclasses.dataclass(frozen=True)
class Control:
    """
    One parameter's control: its kind, range and step, and the help text.

    ``kind`` is 'double' or 'integer' (a slider when ``low`` and ``high`` are set, and a
    number entry), 'bool' (a switch), 'string' (a text entry) or 'other' (shown only).
    """

    name: str
    kind: str
    description: str = ''
    low: float | None = None
    high: float | None = None
    step: float | None = None
    read_only: bool = False
    constraints: str = ''

    @property
    def has_range(self) -> bool:
        """Return whether the descriptor gave a range (then there is a slider)."""
        return self.low is not None and self.high is not None

    def coerce(self, value: Any) -> Any:
        """Return an entry as the parameter's type (a double stays a double when 1 is typed)."""
        if self.kind == 'double':
            return float(value)
        if self.kind == 'integer':
            number = float(value)
            if not number.is_integer():
                raise ValueError(f'{self.name} takes an integer, got {value}')
            return int(number)
        if self.kind == 'bool':
            return bool(value)
        return str(value)


_KINDS = {ParameterType.PARAMETER_DOUBLE: 'double', ParameterType.PARAMETER_INTEGER: 'integer',
          ParameterType.PARAMETER_BOOL: 'bool', ParameterType.PARAMETER_STRING: 'string'}


def control_for(descriptor: ParameterDescriptor, value_type: int) -> Control:
    """
    Return the control of a parameter of ``value_type`` (a ParameterType) and its descriptor.

    The range is the descriptor's floating_point_range or integer_range: the same one rclpy
    enforces on every set, so the page never offers a second list of limits.
    """
    kind = _KINDS.get(value_type, 'other')
    low = high = step = None
    if kind == 'double' and descriptor.floating_point_range:
        span = descriptor.floating_point_range[0]
        low, high = span.from_value, span.to_value
        step = span.step if span.step > 0.0 else _round_step((high - low) / SLIDER_STEPS)
    elif kind == 'integer' and descriptor.integer_range:
        span = descriptor.integer_range[0]
        low, high, step = span.from_value, span.to_value, max(int(span.step), 1)
    return Control(descriptor.name, kind, descriptor.description, low, high, step,
                   descriptor.read_only, descriptor.additional_constraints)


def _round_step(step: float) -> float:
    """Return ``step`` rounded down to 1, 2 or 5 times a power of ten (a slider's tick)."""
    if not (math.isfinite(step) and step > 0.0):
        return 0.001
    power = 10.0 ** math.floor(math.log10(step))
    for factor in (5.0, 2.0, 1.0):
        if factor * power <= step:
            return factor * power
    return power


def python_value(value: ParameterValue) -> Any:
    """Return a ParameterValue as a Python value (None when not set)."""
    return {
        ParameterType.PARAMETER_BOOL: lambda: value.bool_value,
        ParameterType.PARAMETER_INTEGER: lambda: value.integer_value,
        ParameterType.PARAMETER_DOUBLE: lambda: value.double_value,
        ParameterType.PARAMETER_STRING: lambda: value.string_value,
        ParameterType.PARAMETER_BYTE_ARRAY: lambda: list(value.byte_array_value),
        ParameterType.PARAMETER_BOOL_ARRAY: lambda: list(value.bool_array_value),
        ParameterType.PARAMETER_INTEGER_ARRAY: lambda: list(value.integer_array_value),
        ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(value.double_array_value),
        ParameterType.PARAMETER_STRING_ARRAY: lambda: list(value.string_array_value),
    }.get(value.type, lambda: None)()

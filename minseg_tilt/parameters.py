"""Declare and check ROS parameters from a table of specs (description, unit, range)."""

from collections.abc import Iterable, Sequence
import dataclasses
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter


@dataclasses.dataclass(frozen=True)
class Spec:
    """One parameter: its default (which fixes its type), meaning, unit and valid values."""

    name: str
    default: Any
    description: str
    unit: str = ''
    limits: tuple[float, float] | None = None   # inclusive; enforced by rclpy on every set
    choices: tuple | None = None                # allowed values; enforced by :func:`check`
    read_only: bool = False                     # needs a restart to change

    def descriptor(self) -> ParameterDescriptor:
        """Return the ParameterDescriptor that ``ros2 param describe`` shows."""
        text = f'{self.description} [{self.unit}]' if self.unit else self.description
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.limits is not None:
            low, high = self.limits
            if isinstance(self.default, float):
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=float(low), to_value=float(high))]
            else:
                descriptor.integer_range = [
                    IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        if self.choices is not None:
            descriptor.additional_constraints = 'one of: ' + ', '.join(map(str, self.choices))
        return descriptor

    def problem(self, value: Any) -> str | None:
        """Return why ``value`` is not allowed beyond type and range, or None."""
        if self.choices is not None and value not in self.choices:
            return f'{self.name} must be one of {", ".join(map(str, self.choices))}; got {value!r}'
        return None


def declare_all(node: Node, specs: Sequence[Spec]) -> dict[str, Any]:
    """
    Declare every spec on ``node`` and return the values it starts with.

    A start-up value (``-p`` or ``--params-file``) of the wrong type or out of range makes
    rclpy raise; one that breaks ``choices`` raises ValueError with the reason. Either way
    the node does not start with a bad value.
    """
    values = {}
    for spec in specs:
        value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
        reason = spec.problem(value)
        if reason is not None:
            raise ValueError(reason)
        values[spec.name] = value
    return values


def check(specs: Sequence[Spec], parameters: Iterable[Parameter]) -> str | None:
    """Return the reason the first of ``parameters`` is refused by its spec, or None."""
    by_name = {spec.name: spec for spec in specs}
    for parameter in parameters:
        spec = by_name.get(parameter.name)
        if spec is not None:
            reason = spec.problem(parameter.value)
            if reason is not None:
                return reason
    return None

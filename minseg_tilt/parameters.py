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
        # rclpy's own type check gives a reason that does not name the parameter: the type
        # is checked by :meth:`problem` instead, in every node's on-set callback.
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only,
                                         dynamic_typing=True)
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
        """Return why ``value`` is not allowed (type or choice), or None; rclpy checks ranges."""
        expected = type(self.default)
        if type(value) is not expected:
            hint = f' (write {float(value)!r})' if expected is float and type(value) is int else ''
            return (f'{self.name} must be of type {_TYPE_NAMES[expected]}{self._allowed()}, '
                    f'got {_TYPE_NAMES.get(type(value), type(value).__name__)} {value!r}{hint}')
        if self.choices is not None and value not in self.choices:
            return f'{self.name} must be one of {", ".join(map(str, self.choices))}; got {value!r}'
        return None

    def _allowed(self) -> str:
        if self.limits is not None:
            return f' in [{self.limits[0]}, {self.limits[1]}]'
        if self.choices is not None:
            return ' (one of ' + ', '.join(map(str, self.choices)) + ')'
        return ''


_TYPE_NAMES = {bool: 'bool', int: 'integer', float: 'double', str: 'string', list: 'array'}


def declare_all(node: Node, specs: Sequence[Spec]) -> dict[str, Any]:
    """
    Declare every spec on ``node`` and return the values it starts with.

    A start-up value (``-p`` or ``--params-file``) out of range makes rclpy raise; one of
    the wrong type or not among ``choices`` raises ValueError with the reason. Either way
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

"""Declare a config dataclass as ROS parameters (descriptors, ranges) and read it back."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node

from scan_ros.config import ConfigError, check_value, field_info

T = TypeVar('T')


def _descriptor(f: dataclasses.Field, default: Any) -> ParameterDescriptor:
    meta = f.metadata
    text = meta.get('description', '')
    if meta.get('choices'):
        text += f" (one of: {', '.join(meta['choices'])})"
    desc = ParameterDescriptor(description=text, read_only=bool(meta.get('read_only')))
    low, high = meta.get('low'), meta.get('high')
    if low is not None and high is not None and not isinstance(default, (bool, list)):
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=0.0)]
    return desc


def declare_config(node: Node, cls: type[T], prefix: str = '') -> T:
    """Declare every field of ``cls`` as a parameter of ``node`` and return the values.

    Values that come from a parameter file are checked against the field's range and
    choices; a bad one raises :class:`ConfigError` naming the parameter.
    Later changes are validated the same way (see :func:`validate_changes`).
    """
    values = {}
    for f, default in field_info(cls):
        name = prefix + f.name
        param = node.declare_parameter(name, default, _descriptor(f, default))
        value = param.value
        if isinstance(default, list) and value is None:
            value = []
        try:
            values[f.name] = check_value(cls, f.name, value, default)
        except ConfigError as exc:
            raise ConfigError(f'parameter {name}: {exc}') from None
    return cls(**values)


def validate_changes(cls: type, params: list, prefix: str = '') -> SetParametersResult:
    """An on-set-parameters check: ranges and choices of ``cls``'s fields."""
    defaults = {prefix + f.name: (f.name, d) for f, d in field_info(cls)}
    for p in params:
        if p.name in defaults:
            field_name, default = defaults[p.name]
            try:
                check_value(cls, field_name, p.value, default)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)

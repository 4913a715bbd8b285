"""Typed configuration: every tunable of the package is a dataclass field, loaded here.

A configuration class is a plain dataclass whose fields are made with :func:`setting`.
The field carries its description and allowed range, so the same declaration serves

* the ROS nodes, which declare one parameter per field with a descriptor and a range
  (:func:`scan_ros.nodes.parameters.declare_config`), and
* plain Python (the command-line tools, the virtual bench, notebooks), which load the
  same values from the ROS parameter files in ``config/`` with :func:`load_section`.

Nothing here imports rclpy.
"""

from __future__ import annotations

import array
import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar('T')

PACKAGE = 'scan_ros'


class ConfigError(ValueError):
    """A configuration value or file is wrong; the message names the key and the problem."""


def setting(default: Any, description: str, *, low: float | None = None,
            high: float | None = None, choices: Sequence[str] | None = None,
            read_only: bool = False) -> Any:
    """A dataclass field with the metadata a ROS parameter descriptor needs.

    ``low``/``high`` bound numbers (inclusive); ``choices`` restricts strings;
    ``read_only`` marks values that need a restart (ports, protocol, backend).
    Lists are allowed as defaults (they are copied per instance).
    """
    meta = {'description': description, 'low': low, 'high': high,
            'choices': tuple(choices) if choices else None, 'read_only': read_only}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def field_info(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    """Fields of a config dataclass with their default values."""
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            raise TypeError(f'{cls.__name__}.{f.name} needs a default')
        out.append((f, default))
    return out


def check_value(cls: type, name: str, value: Any, default: Any) -> Any:
    """Coerce ``value`` to the type of ``default`` and check the field's range or choices."""
    meta = {f.name: f.metadata for f in dataclasses.fields(cls)}[name]
    where = f'{cls.__name__}.{name}'
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'{where}: expected true/false, got {value!r}')
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'{where}: expected an integer, got {value!r}')
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{where}: expected a number, got {value!r}')
        value = float(value)
        if value != value:   # NaN passes every range comparison
            raise ConfigError(f'{where}: expected a number, got nan')
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f'{where}: expected a string, got {value!r}')
    elif isinstance(default, list):
        # rclpy hands array parameters over as array.array (double/integer arrays)
        if not isinstance(value, (list, tuple, array.array)):
            raise ConfigError(f'{where}: expected a list, got {value!r}')
        value = list(value)
        if default and isinstance(default[0], float):
            value = [float(v) for v in value]
    low, high, choices = meta.get('low'), meta.get('high'), meta.get('choices')
    items = value if isinstance(value, list) else [value]
    for item in items:
        if isinstance(item, (int, float)) and not isinstance(item, bool):
            if low is not None and item < low:
                raise ConfigError(f'{where}: {item} is below the minimum {low}')
            if high is not None and item > high:
                raise ConfigError(f'{where}: {item} is above the maximum {high}')
    if choices and value not in choices:
        raise ConfigError(f'{where}: {value!r} is not one of {", ".join(choices)}')
    return value


def from_mapping(cls: type[T], values: Mapping[str, Any], source: str = '') -> T:
    """Build ``cls`` from a mapping; unknown keys and bad values raise :class:`ConfigError`."""
    known = {f.name: d for f, d in field_info(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in known:
            near = ', '.join(sorted(known))
            raise ConfigError(f'{source or cls.__name__}: unknown key {key!r} (known: {near})')
        kwargs[key] = check_value(cls, key, value, known[key])
    return cls(**kwargs)


def read_yaml(path: str | os.PathLike) -> Any:
    """Read a YAML file; any OS, decoding or YAML error raises a one-line :class:`ConfigError`."""
    try:
        with open(path, encoding='utf-8') as stream:
            return yaml.safe_load(stream)
    except FileNotFoundError:
        raise ConfigError(f'{path}: no such file') from None
    except IsADirectoryError:
        raise ConfigError(f'{path}: is a directory, not a YAML file') from None
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read ({exc.strerror or type(exc).__name__})') from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at '
                          f'offset {exc.start})') from None
    except ValueError as exc:      # e.g. a path with a NUL byte
        raise ConfigError(f'{path!r}: not a usable path ({exc})') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' line {mark.line + 1}' if mark is not None else ''
        raise ConfigError(f'{path}:{where} is not valid YAML') from None


def load_section(cls: type[T], path: str | os.PathLike, node_name: str) -> T:
    """Load one node's ``ros__parameters`` from a ROS parameter file into ``cls``.

    Values under ``/**`` apply to every node and are overridden by the node's own section;
    keys of other nodes are ignored, keys unknown to ``cls`` in its own section are errors.
    """
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping of node names')
    merged: dict[str, Any] = {}
    known = {f.name for f in dataclasses.fields(cls)}
    for key in ('/**', node_name, '/' + node_name):
        section = data.get(key)
        if section is None:
            for name, sec in data.items():  # namespaced keys like /scan/servo_node
                if isinstance(name, str) and name.rstrip('/').split('/')[-1] == node_name \
                        and key == node_name:
                    section = sec
        if not section:
            continue
        params = section.get('ros__parameters', {}) if isinstance(section, dict) else {}
        if key == '/**':
            params = {k: v for k, v in params.items() if k in known}
        merged.update(params)
    return from_mapping(cls, merged, f'{path} [{node_name}]')


def share_dir() -> Path:
    """The package's data folder: the installed share/scan_ros, or the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE))
    except Exception:  # not installed with colcon, or no ament index on the path
        return Path(__file__).resolve().parent.parent


def config_path(name: str) -> Path:
    """Path of a file in config/, e.g. ``config_path('sim_rig.yaml')``."""
    path = share_dir() / 'config' / name
    if not path.exists():
        source = Path(__file__).resolve().parent.parent / 'config' / name
        if source.exists():
            return source
    return path

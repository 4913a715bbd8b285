"""Message definitions and QoS descriptions in the form rosbag2 stores them in MCAP files.

* :func:`message_definition` builds the ``ros2msg`` schema text: the type's own ``.msg``
  file, then every type it depends on (recursively, each once), each preceded by a line of
  80 ``=`` and ``MSG: pkg/Type``. The ``.msg`` files come from the ament index
  (``share/<pkg>/msg/``) on ``AMENT_PREFIX_PATH``; dependencies are visited in sorted
  order, depth first, as rosbag2's local definition source does, so the text matches
  what ``ros2 bag record`` writes for the same installation.
* :class:`QosDescription` / :func:`qos_yaml` write the channel metadata
  ``offered_qos_profiles`` in the YAML form of rosbag2 metadata version 9 (Jazzy): policy
  names as strings, durations as ``{sec, nsec}``.

Nothing here imports rclpy.
"""

from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml

PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})

DELIMITER = '=' * 80 + '\n'

_TYPE_NAME = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:(msg)/)?([A-Za-z][A-Za-z0-9_]*)$')


class DefinitionError(LookupError):
    """A message type is malformed or its .msg file is not installed (one line)."""


def split_type_name(type_name: str) -> tuple[str, str]:
    """``'sensor_msgs/msg/JointState'`` or ``'sensor_msgs/JointState'`` -> (package, type)."""
    match = _TYPE_NAME.match(type_name)
    if not match:
        raise DefinitionError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    return match.group(1), match.group(3)


def _prefixes() -> list[Path]:
    """AMENT_PREFIX_PATH, then this interpreter's prefix (the PyPI ROS wheels install their
    .msg files under <venv>/share without setting AMENT_PREFIX_PATH)."""
    raw = os.environ.get('AMENT_PREFIX_PATH', '')
    out = [Path(p) for p in raw.split(os.pathsep) if p]
    if Path(sys.prefix) not in out:
        out.append(Path(sys.prefix))
    return out


@lru_cache(maxsize=256)
def _msg_text(package: str, name: str, prefixes: tuple[Path, ...]) -> str:
    for prefix in prefixes:
        path = prefix / 'share' / package / 'msg' / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    where = ', '.join(str(p) for p in prefixes) or 'AMENT_PREFIX_PATH is empty'
    raise DefinitionError(f'no definition of {package}/msg/{name} under {where}')


def field_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text as ``pkg/Type``, sorted, without repeats."""
    deps = set()
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]
        token = re.sub(r'\[[^\]]*\]$', '', token)      # arrays: T[], T[3], T[<=5]
        token = re.sub(r'<=\d+$', '', token)            # bounded strings: string<=10
        if token in PRIMITIVE_TYPES:
            continue
        if '/' not in token:
            token = f'{package}/{token}'
        pkg, name = split_type_name(token)
        deps.add(f'{pkg}/{name}')
    return sorted(deps)


def message_definition(type_name: str, prefixes: list[Path] | None = None) -> str:
    """The complete ``ros2msg`` definition text of ``type_name`` (see module docstring)."""
    search = tuple(prefixes if prefixes is not None else _prefixes())
    seen: set[str] = set()

    def expand(package: str, name: str, depth: int) -> str:
        if depth > 50:
            raise DefinitionError(f'definition of {type_name} nests too deeply')
        text = _msg_text(package, name, search)
        out = text
        for dep in field_dependencies(text, package):
            if dep in seen:
                continue
            seen.add(dep)
            dep_pkg, dep_name = split_type_name(dep)
            out += '\n' + DELIMITER + f'MSG: {dep}\n' + expand(dep_pkg, dep_name, depth + 1)
        return out

    package, name = split_type_name(type_name)
    return expand(package, name, 0)


def full_type_name(type_name: str) -> str:
    """``'pkg/Type'`` or ``'pkg/msg/Type'`` -> ``'pkg/msg/Type'`` (the MCAP schema name)."""
    package, name = split_type_name(type_name)
    return f'{package}/msg/{name}'


@dataclass(frozen=True)
class QosDescription:
    """One endpoint's QoS as rosbag2 records it (policy short names, durations in ns)."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: str = 'system_default'
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False


def _duration(ns: int) -> dict[str, int]:
    ns = max(int(ns), 0)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_yaml(profiles: list[QosDescription]) -> str:
    """The ``offered_qos_profiles`` channel metadata string (empty list -> ``''``)."""
    if not profiles:
        return ''
    items = [{
        'history': p.history,
        'depth': int(p.depth),
        'reliability': p.reliability,
        'durability': p.durability,
        'deadline': _duration(p.deadline_ns),
        'lifespan': _duration(p.lifespan_ns),
        'liveliness': p.liveliness,
        'liveliness_lease_duration': _duration(p.liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(p.avoid_ros_namespace_conventions),
    } for p in profiles]
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False)

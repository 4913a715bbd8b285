"""Geometry, material and cable parameters of the static model, in SI units.

The shipped values (``config/scan_manipulator.yaml``) are the paper's Table I plus the
decisions documented in :mod:`scan_ros.model` (one CAFP per joint, cable radius).
The YAML may give a length in mm or m, an angle in deg or rad and the modulus in GPa or
Pa: the key's suffix says which. Unknown keys, unknown units and implausible values
(usually a unit mistake) raise :class:`ParameterError` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any

from scan_ros.config import ConfigError, config_path, read_yaml


class ParameterError(ConfigError):
    """A model parameter is unknown, in an unknown unit, or out of its plausible range."""


@dataclass(frozen=True)
class TubeParameters:
    """One notched tube and the flexural beam it contributes to every joint (Table I)."""

    name: str
    outer_radius_m: float
    inner_radius_m: float
    tilt_rad: float          # beta_i, beam tilt from the tube axis
    beam_length_m: float     # L_i
    beam_offset_m: float     # w_i, lower beam end to the axis
    beam_thickness_m: float  # t_i, in the bending plane
    beam_depth_m: float      # d_i, radial


@dataclass(frozen=True)
class ManipulatorParameters:
    """Everything the model needs (SI)."""

    tubes: tuple[TubeParameters, ...]
    design: str = 'scan'
    sections: int = 19
    base_height_m: float = 5.0e-3
    backbone_height_m: float = 1.6e-3
    disk_height_m: float = 0.4e-3
    section_inertia: str = 'elliptical'
    pivots_per_joint: int = 1
    youngs_modulus_pa: float = 80.2e9
    friction_coefficient: float = 0.08
    cable_radius_m: float = 1.61e-3
    cables: tuple[float, ...] = (1.0, -1.0)
    knot_every: int = 2
    first_knot: int = 1
    strain_limit: float = 0.05
    cable_axial_stiffness_n: float = 1571.0
    extra: dict = field(default_factory=dict, compare=False)

    def replace(self, **changes: Any) -> ManipulatorParameters:
        """A copy with some fields changed, checked like a loaded file."""
        new = dataclasses.replace(self, **changes)
        validate(new)
        return new

    @property
    def flexible_length_m(self) -> float:
        return self.sections * (self.backbone_height_m + self.disk_height_m)

    @property
    def knot_disks(self) -> list[int]:
        """1-based disk indices carrying a routing knot; the last one anchors the cable."""
        disks = list(range(self.first_knot, self.sections + 1, self.knot_every))
        if disks[-1] != self.sections:
            disks.append(self.sections)
        return disks


# stem -> (unit suffixes with their factor to SI, plausible SI range)
_LENGTH = {'mm': 1e-3, 'm': 1.0}
_ANGLE = {'deg': math.pi / 180.0, 'rad': 1.0}
_TUBE_KEYS = {
    'outer_diameter': (_LENGTH, (0.2e-3, 20e-3)),
    'inner_diameter': (_LENGTH, (0.0, 20e-3)),
    'tilt': (_ANGLE, (0.0, math.radians(80.0))),
    'beam_length': (_LENGTH, (0.1e-3, 20e-3)),
    'beam_offset': (_LENGTH, (0.0, 10e-3)),
    'beam_thickness': (_LENGTH, (0.01e-3, 5e-3)),
    'beam_depth': (_LENGTH, (0.01e-3, 5e-3)),
}
_TOP_KEYS = {
    'base_height': (_LENGTH, (0.0, 0.2)),
    'backbone_height': (_LENGTH, (0.1e-3, 20e-3)),
    'disk_height': (_LENGTH, (0.0, 20e-3)),
    'youngs_modulus': ({'gpa': 1e9, 'pa': 1.0}, (1e9, 400e9)),
    'cable_radius': (_LENGTH, (0.0, 20e-3)),
}
_PLAIN_KEYS = {
    'design': str, 'sections': int, 'section_inertia': str, 'pivots_per_joint': int,
    'friction_coefficient': float, 'cables': list, 'knot_every': int, 'first_knot': int,
    'strain_limit': float, 'cable_axial_stiffness_n': float, 'tubes': list,
}


def _unit_value(key: str, value: Any, table: dict, where: str) -> tuple[str, float] | None:
    for stem, (units, (low, high)) in table.items():
        if key == stem or key.startswith(stem + '_'):
            unit = key[len(stem) + 1:]
            if unit not in units:
                allowed = ', '.join(f'{stem}_{u}' for u in units)
                raise ParameterError(f"{where}: unit '{unit or '(none)'}' of {key} is not "
                                     f'supported (use {allowed})')
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f'{where}: {key} must be a number, got {value!r}')
            si = float(value) * units[unit]
            if not low <= si <= high:
                raise ParameterError(f'{where}: {key} = {value} is outside the plausible range '
                                     f'{low / units[unit]:g} to {high / units[unit]:g} '
                                     f'{unit} (wrong unit?)')
            return stem, si
    return None


def _tube(raw: Any, where: str) -> TubeParameters:
    if not isinstance(raw, dict):
        raise ParameterError(f'{where}: a tube must be a mapping')
    values: dict[str, float] = {}
    name = str(raw.get('name', where))
    for key, value in raw.items():
        if key == 'name':
            continue
        hit = _unit_value(key, value, _TUBE_KEYS, where)
        if hit is None:
            raise ParameterError(f'{where}: unknown key {key!r}')
        values[hit[0]] = hit[1]
    missing = sorted(set(_TUBE_KEYS) - set(values))
    if missing:
        raise ParameterError(f'{where}: missing {", ".join(missing)}')
    return TubeParameters(
        name=name, outer_radius_m=values['outer_diameter'] / 2,
        inner_radius_m=values['inner_diameter'] / 2, tilt_rad=values['tilt'],
        beam_length_m=values['beam_length'], beam_offset_m=values['beam_offset'],
        beam_thickness_m=values['beam_thickness'], beam_depth_m=values['beam_depth'])


def parameters_from_mapping(data: Any, source: str = 'parameters') -> ManipulatorParameters:
    """Build and validate parameters from a mapping shaped like the YAML file."""
    if not isinstance(data, dict):
        raise ParameterError(f'{source}: expected a mapping')
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        hit = _unit_value(key, value, _TOP_KEYS, source)
        if hit is not None:
            stem, si = hit
            kwargs[{'youngs_modulus': 'youngs_modulus_pa'}.get(stem, stem + '_m')] = si
            continue
        if key not in _PLAIN_KEYS:
            raise ParameterError(f'{source}: unknown key {key!r}')
        kind = _PLAIN_KEYS[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ParameterError(f'{source}: {key} must be {kind.__name__}, got {value!r}')
        if key == 'tubes':
            kwargs['tubes'] = tuple(_tube(t, f'{source}: tubes[{i}]') for i, t in enumerate(value))
        elif key == 'cables':
            kwargs['cables'] = tuple(float(c) for c in value)
        else:
            kwargs[key] = value
    if 'tubes' not in kwargs:
        raise ParameterError(f'{source}: no tubes given')
    params = ManipulatorParameters(**kwargs)
    validate(params, source)
    return params


def validate(p: ManipulatorParameters, source: str = 'parameters') -> None:
    """Check that the parameters describe a manipulator that can be assembled."""
    def bad(msg: str) -> None:
        raise ParameterError(f'{source}: {msg}')

    if p.design not in ('scan', 'rectangular'):
        bad(f"design must be 'scan' or 'rectangular', got {p.design!r}")
    if p.section_inertia not in ('elliptical', 'rectangular'):
        bad(f"section_inertia must be 'elliptical' or 'rectangular', got {p.section_inertia!r}")
    if not 1 <= p.sections <= 200:
        bad(f'sections must be 1 to 200, got {p.sections}')
    if p.pivots_per_joint not in (1, 2):
        bad(f'pivots_per_joint must be 1 or 2, got {p.pivots_per_joint}')
    if not 0.0 <= p.friction_coefficient < 1.0:
        bad(f'friction_coefficient must be in [0, 1), got {p.friction_coefficient}')
    if not 0.0 < p.strain_limit < 0.2:
        bad(f'strain_limit must be in (0, 0.2), got {p.strain_limit}')
    if not 1 <= p.knot_every <= p.sections or not 1 <= p.first_knot <= p.sections:
        bad('knot_every and first_knot must lie between 1 and the number of sections')
    if not 1 <= len(p.cables) <= 2 or any(c not in (1.0, -1.0) for c in p.cables):
        bad('cables must list one or two sides, each +1 or -1')
    if not p.youngs_modulus_pa > 0 or not p.cable_axial_stiffness_n > 0:
        bad('youngs_modulus and cable_axial_stiffness_n must be positive')
    if len(p.tubes) != 2:
        bad(f'a joint needs exactly two tubes (crossing beams), got {len(p.tubes)}')
    for tube in p.tubes:
        where = f'tube {tube.name}'
        if tube.inner_radius_m >= tube.outer_radius_m:
            bad(f'{where}: inner diameter must be smaller than the outer diameter')
        if p.design == 'scan':
            height = tube.beam_length_m * math.cos(tube.tilt_rad)
            if abs(height - p.backbone_height_m) > 0.1 * p.backbone_height_m:
                bad(f'{where}: beam length x cos(tilt) = {height * 1e3:.3f} mm does not span '
                    f'the {p.backbone_height_m * 1e3:.3f} mm backbone: cannot assemble')
            reach = tube.beam_length_m * math.sin(tube.tilt_rad) - tube.beam_offset_m
            if reach < 0 or reach > tube.outer_radius_m * 1.05:
                bad(f'{where}: the beam ends {reach * 1e3:.3f} mm across the axis, outside '
                    'the tube: cannot assemble')
        if tube.beam_depth_m > tube.outer_radius_m - tube.inner_radius_m + 1e-9:
            bad(f'{where}: beam depth exceeds the tube wall')
    if p.cable_radius_m > 3 * max(t.outer_radius_m for t in p.tubes):
        bad('cable_radius is far outside the tube')


def load_parameters(path: str | os.PathLike | None = None) -> ManipulatorParameters:
    """Load model parameters from YAML; ``None`` = the shipped config/scan_manipulator.yaml."""
    path = config_path('scan_manipulator.yaml') if path is None else path
    return parameters_from_mapping(read_yaml(path), str(path))

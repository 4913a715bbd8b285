"""Display units to newtons, and the per-channel calibration (scale, offset, tare)."""

from __future__ import annotations

import math

STANDARD_GRAVITY = 9.80665  # m/s^2, the conventional value used for kgf

# newtons per displayed unit; keys are canonical unit names
NEWTONS_PER_UNIT: dict[str, float] = {
    'N': 1.0,
    'kN': 1000.0,
    'kg': STANDARD_GRAVITY,
    'g': STANDARD_GRAVITY / 1000.0,
    't': STANDARD_GRAVITY * 1000.0,
    'lb': 0.45359237 * STANDARD_GRAVITY,      # pound-force
    'oz': 0.028349523125 * STANDARD_GRAVITY,  # ounce-force
}

# what a display may print (case-insensitive) -> canonical name
_ALIASES = {
    'n': 'N', 'kn': 'kN', 'kg': 'kg', 'kgf': 'kg', 'g': 'g', 'gf': 'g', 't': 't',
    'lb': 'lb', 'lbs': 'lb', 'lbf': 'lb', 'oz': 'oz', 'ozf': 'oz',
}

UNITS = tuple(NEWTONS_PER_UNIT)


def canonical_unit(text: str) -> str | None:
    """The canonical unit name for what a display printed ('KG' -> 'kg'), or None."""
    return _ALIASES.get(text.strip().lower())


def to_newtons(value: float, unit: str) -> float:
    """Convert a displayed value in ``unit`` (canonical name) to newtons."""
    return value * NEWTONS_PER_UNIT[unit]


def from_newtons(force_n: float, unit: str) -> float:
    """Convert newtons to the displayed value in ``unit`` (what an emulated display shows)."""
    return force_n / NEWTONS_PER_UNIT[unit]


class Calibration:
    """One channel: ``tension = scale * force_n + offset_n - tare_n``.

    ``scale`` and ``offset_n`` come from a calibration against known weights; the tare is
    set at run time (:meth:`tare`) so the present reading becomes zero.
    """

    def __init__(self, scale: float = 1.0, offset_n: float = 0.0) -> None:
        self.scale = float(scale)
        self.offset_n = float(offset_n)
        self.tare_n = 0.0

    def calibrated(self, force_n: float) -> float:
        """Scale and offset applied, tare not."""
        return self.scale * force_n + self.offset_n

    def apply(self, force_n: float) -> float:
        """The channel's tension [N] for a raw force [N]."""
        return self.calibrated(force_n) - self.tare_n

    def tare(self, force_n: float) -> None:
        """Make ``force_n`` (a raw reading) read zero from now on."""
        value = self.calibrated(force_n)
        if not math.isfinite(value):
            raise ValueError('cannot tare on an overloaded or invalid reading')
        self.tare_n = value

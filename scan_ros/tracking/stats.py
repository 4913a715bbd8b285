"""Median and percentile of a short 1-D array, as numpy computes them (linear
interpolation), without numpy's general-purpose overhead: ``np.median`` and
``np.percentile`` spend tens of microseconds on argument handling, several times per frame,
for arrays of a few dozen values. NaN anywhere gives NaN, as in numpy."""

from __future__ import annotations

import math

import numpy as np


def _sorted(values: np.ndarray | list, what: str) -> np.ndarray | None:
    """The values sorted (float64), or None if any is NaN (NaN sorts last)."""
    x = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if len(x) == 0:
        raise ValueError(f'{what} of an empty array')
    return None if math.isnan(x[-1]) else x


def percentile(values: np.ndarray | list, q: float) -> float:
    """The ``q``-th percentile (0-100) of ``values`` (numpy's default, 'linear' method)."""
    x = _sorted(values, 'percentile')
    if x is None:
        return math.nan
    n = len(x)
    index = (n - 1) * (q / 100.0)
    lo = math.floor(index)
    t = index - lo
    a = float(x[lo])
    b = float(x[min(lo + 1, n - 1)])
    diff = b - a
    # numpy's _lerp: from the nearer end
    return b - diff * (1.0 - t) if t >= 0.5 else a + diff * t


def median(values: np.ndarray | list) -> float:
    """The median of ``values`` (the mean of the two middle ones for an even count)."""
    x = _sorted(values, 'median')
    if x is None:
        return math.nan
    mid = len(x) // 2
    return float(x[mid]) if len(x) % 2 else 0.5 * (float(x[mid - 1]) + float(x[mid]))

"""Cycle-time statistics of the servo loop: percentiles, the longest cycle, late cycles.

Pure Python. :class:`CycleStats` takes the period between successive cycle starts (what the
servos see between two goal writes). It keeps the recent periods exactly (for diagnostics:
the last ``window`` cycles) and every period since the start in a histogram with bins 2 %
wide (for a whole run: the bench), so a node that runs for days keeps a fixed memory.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

_BIN_RATIO = 1.02
_BIN_MIN_S = 1e-4            # periods below 0.1 ms share the first bin
_BINS = int(math.ceil(math.log(1e3 / _BIN_MIN_S) / math.log(_BIN_RATIO))) + 1


@dataclass
class CycleSummary:
    """Percentiles of the cycle period [s] and the late-cycle count of a set of cycles."""

    cycles: int
    p50_s: float
    p99_s: float
    max_s: float
    late: int


def is_late(period_s: float, nominal_s: float, factor: float) -> bool:
    """A cycle is late when it started more than ``factor`` nominal periods after the last."""
    return period_s > factor * nominal_s


class CycleStats:
    """Cycle periods of one loop (see the module docstring)."""

    def __init__(self, nominal_s: float, late_factor: float = 2.0, window: int = 2000) -> None:
        self.nominal_s = nominal_s
        self.late_factor = late_factor
        self._recent: deque[float] = deque(maxlen=window)
        self._recent_late: deque[bool] = deque(maxlen=window)
        self._bins = [0] * _BINS
        self._lock = threading.Lock()     # added on the bus thread, read for diagnostics
        self.cycles = 0
        self.late = 0
        self.max_s = 0.0

    def add(self, period_s: float) -> bool:
        """Count one cycle period; returns whether the cycle was late."""
        late = is_late(period_s, self.nominal_s, self.late_factor)
        with self._lock:
            self._recent.append(period_s)
            self._recent_late.append(late)
            self._bins[_bin(period_s)] += 1
            self.cycles += 1
            self.late += late
            self.max_s = max(self.max_s, period_s)
        return late

    def recent(self) -> CycleSummary:
        """The last ``window`` cycles, exactly."""
        with self._lock:
            values, late = sorted(self._recent), sum(self._recent_late)
        if not values:
            return CycleSummary(0, math.nan, math.nan, math.nan, 0)
        return CycleSummary(len(values), _percentile(values, 50), _percentile(values, 99),
                            values[-1], late)

    def total(self) -> CycleSummary:
        """Every cycle since the start (percentiles to within 2 %, the maximum exact)."""
        with self._lock:
            bins, cycles, late, longest = list(self._bins), self.cycles, self.late, self.max_s
        if not cycles:
            return CycleSummary(0, math.nan, math.nan, math.nan, 0)
        return CycleSummary(cycles, min(_bin_percentile(bins, cycles, 50, longest), longest),
                            min(_bin_percentile(bins, cycles, 99, longest), longest),
                            longest, late)


def _bin_percentile(bins: list[int], cycles: int, q: float, longest: float) -> float:
    rank = q / 100.0 * cycles
    seen = 0
    for i, n in enumerate(bins):
        seen += n
        if n and seen >= rank:
            return _BIN_MIN_S * _BIN_RATIO ** (i - 0.5) if i else _BIN_MIN_S
    return longest


def _bin(period_s: float) -> int:
    if period_s <= _BIN_MIN_S:
        return 0
    return min(_BINS - 1, 1 + int(math.log(period_s / _BIN_MIN_S) / math.log(_BIN_RATIO)))


def _percentile(sorted_values: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default method)."""
    pos = q / 100.0 * (len(sorted_values) - 1)
    low = int(math.floor(pos))
    high = min(low + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (pos - low)

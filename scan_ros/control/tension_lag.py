"""How far the measured tensions lag the setpoints sent (no ROS): the tension loop's delay.

servo_node's tension loop lags a moving setpoint, and by how much depends on the bench:
its overshoot bound lets a cable lead the position of the newest reading by only
``(setpoint + max_overshoot_n - reading) / stiffness``, so the older the readings it gets
(the load cells' rate, their delivery on a busy PC), the further the tension falls behind
a ramp (0.2 s on a loaded 2-core machine against 0.05 s with fresh readings). The shape
controller leads a stream by this delay (see ``ShapeControllerConfig.lead_s``).

Measured, not assumed: each tension reading, taken at ``t``, is looked up in the history
of the setpoints sent to that cable; when they ramped one way over the last
``max_lag_s`` (at least ``min_rate_n_s``), the reading equals the setpoint of some moment
``t - lag``, and that lag, filtered, is the estimate (pulled in and paid out alike: a
lead by a lag of each direction of its own was tried, and tracked worse). Readings on a
setpoint at rest, turning, or out of the ramp's range say nothing and are skipped.
"""

from __future__ import annotations

import bisect
from collections import deque


class TensionLag:
    """Online estimate of the delay from a setpoint to the measured tension [s]."""

    def __init__(self, max_lag_s: float = 0.5, min_rate_n_s: float = 0.2,
                 weight: float = 0.05, initial_s: float = 0.0) -> None:
        self.max_lag_s = max_lag_s
        self.min_rate_n_s = min_rate_n_s
        self.weight = weight
        self.lag_s = initial_s
        self.samples = 0
        self._sent: dict[str, deque[tuple[float, float]]] = {}

    def sent(self, t: float, setpoints_n: dict[str, float]) -> None:
        """The setpoints sent at ``t`` (times increasing)."""
        for cable, value in setpoints_n.items():
            hist = self._sent.setdefault(cable, deque())
            if hist and t <= hist[-1][0]:
                continue
            hist.append((t, float(value)))
            while len(hist) > 2 and hist[1][0] < t - 2.0 * self.max_lag_s:
                hist.popleft()

    def measured(self, t: float, tensions_n: dict[str, float]) -> None:
        """Readings taken at ``t``: each one on a ramping setpoint updates the estimate."""
        for cable, value in tensions_n.items():
            lag = self.lag_of(cable, t, float(value))
            if lag is not None:
                self.lag_s += self.weight * (lag - self.lag_s)
                self.samples += 1

    def lag_of(self, cable: str, t: float, tension_n: float) -> float | None:
        """How long before ``t`` the setpoint of ``cable`` was ``tension_n`` (None: the
        setpoint did not ramp one way through it within ``max_lag_s``)."""
        hist = self._sent.get(cable)
        if not hist or hist[0][0] > t - self.max_lag_s:
            return None
        times = [h[0] for h in hist]
        lo = bisect.bisect_right(times, t - self.max_lag_s) - 1
        hi = bisect.bisect_right(times, t) - 1
        window = list(hist)[lo:hi + 1]
        if window[-1][0] < t:                     # the newest setpoint holds until now
            window.append((t, window[-1][1]))
        values = [v for _, v in window]
        rising = all(b >= a for a, b in zip(values, values[1:], strict=False))
        falling = all(b <= a for a, b in zip(values, values[1:], strict=False))
        span = values[-1] - values[0]
        if not (rising or falling) or \
                abs(span) < self.min_rate_n_s * (window[-1][0] - window[0][0]) or span == 0.0:
            return None
        if not min(values[0], values[-1]) < tension_n < max(values[0], values[-1]):
            return None                      # (at either end it fits any lag beyond)
        for (t0, v0), (t1, v1) in zip(reversed(window[:-1]), reversed(window[1:]),
                                      strict=True):
            if min(v0, v1) <= tension_n <= max(v0, v1):     # newest crossing, walking back
                at = t1 if v1 == v0 else t0 + (tension_n - v0) * (t1 - t0) / (v1 - v0)
                return max(0.0, t - at)
        return None

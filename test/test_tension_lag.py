"""The tension loop's lag, measured from the setpoints sent and the tensions read."""

from __future__ import annotations

import pytest

from scan_ros.control.tension_lag import TensionLag


def ramp(lag_s: float, until_s: float = 3.0, rate_n_s: float = 0.6) -> TensionLag:
    """Setpoints ramping at 25 Hz; readings at 50 Hz that follow them ``lag_s`` late."""
    est = TensionLag(max_lag_s=0.5)
    t = 0.0
    for i in range(int(until_s * 50)):
        t = i * 0.02
        if i % 2 == 0:
            est.sent(t, {'cable_a': 1.0 + rate_n_s * t, 'cable_b': 0.0})
        est.measured(t, {'cable_a': 1.0 + rate_n_s * max(t - lag_s, 0.0), 'cable_b': 0.0})
    return est


@pytest.mark.parametrize('lag_s', [0.05, 0.2, 0.35])
def test_the_lag_of_a_ramp_is_measured(lag_s):
    est = ramp(lag_s)
    assert est.samples > 50
    assert est.lag_s == pytest.approx(lag_s, abs=0.02)


def test_a_setpoint_at_rest_or_turning_says_nothing():
    est = TensionLag(max_lag_s=0.5, initial_s=0.08)
    for i in range(100):                       # held: any reading fits any lag
        t = i * 0.02
        est.sent(t, {'cable_a': 2.0})
        est.measured(t, {'cable_a': 1.9})
    for i in range(100, 150):                  # up and down within the window
        t = i * 0.02
        est.sent(t, {'cable_a': 2.0 + (0.1 if i % 10 < 5 else -0.1)})
        est.measured(t, {'cable_a': 2.0})
    assert est.samples == 0 and est.lag_s == 0.08


def test_a_reading_outside_the_ramp_says_nothing():
    est = TensionLag(max_lag_s=0.3)
    for i in range(50):
        est.sent(i * 0.02, {'cable_a': 1.0 + 0.02 * i})
    # a reading the setpoints of the last 0.3 s never passed through (lag beyond max)
    assert est.lag_of('cable_a', 0.98, 1.0) is None
    assert est.lag_of('cable_a', 0.98, 1.90) == pytest.approx(0.08, abs=1e-9)

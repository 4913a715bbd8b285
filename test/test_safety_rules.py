"""The servo-side safety rules one by one (scan_ros/control/safety_rules.py), the cycle-time
statistics, and which signals take the safe stop (scan_ros/stop_signals.py)."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from scan_ros import stop_signals
from scan_ros.control.cycle_stats import CycleStats, is_late
from scan_ros.control.safety_rules import (
    blind_pull_limit,
    over_ceiling,
    position_span_since,
    pull_bound_m,
    release_bound_m,
)


@pytest.mark.parametrize('reading, over', [
    (9.99, False), (10.0, False), (10.01, True), (-3.0, False),
    (math.inf, True), (-math.inf, True), (math.nan, True)])
def test_over_ceiling_includes_every_non_finite_reading(reading, over):
    assert over_ceiling(reading, 10.0) is over


def test_blind_pull_limit_starts_at_the_lesser_of_position_and_goal_and_only_falls():
    limit = blind_pull_limit(None, 0.30, 0.32)       # pulling when the tension went stale
    assert limit == 0.30
    assert blind_pull_limit(None, 0.30, 0.25) == 0.25   # releasing: where it was going
    limit = blind_pull_limit(limit, 0.30, 0.30)
    assert limit == 0.30
    limit = blind_pull_limit(limit, 0.20, 0.0)        # a release was sent
    assert limit == 0.0
    for goal in (0.6, 0.3, 0.1):                      # later goals cannot raise it again
        limit = blind_pull_limit(limit, 0.0, min(goal, limit))
        assert limit == 0.0


def test_blind_pull_limit_does_not_follow_a_servo_that_sags_under_load():
    # a loaded servo sits a few counts short of its goal: the limit stays at the goal
    limit = blind_pull_limit(None, 0.300, 0.300)
    for _ in range(100):
        goal = min(0.300, limit)
        limit = blind_pull_limit(limit, goal - 0.004, goal)
    assert limit == 0.300


def test_position_span_since_starts_at_the_last_record_before_the_reading():
    history = [(0.00, 1.0), (0.01, 1.2), (0.02, 1.5), (0.03, 1.4)]
    assert position_span_since(history, 0.015) == (1.2, 1.5)
    assert position_span_since(history, 0.01) == (1.2, 1.5)
    assert position_span_since(history, 0.025) == (1.4, 1.5)
    assert position_span_since(history, -1.0) == (1.0, 1.5)     # older than every record
    with pytest.raises(ValueError):
        position_span_since([], 0.0)


def test_pull_and_release_bounds_allow_exactly_the_overshoot_margin():
    k, margin = 8000.0, 0.05
    goal = pull_bound_m(0.004, 2.0, 2.5, k, margin)
    assert goal == pytest.approx(0.004 + 0.55 / k)
    assert 2.0 + k * (goal - 0.004) == pytest.approx(2.5 + margin)   # a cable that stiff
    assert pull_bound_m(0.004, 2.6, 2.5, k, margin) == 0.004          # already over: no pull
    goal = release_bound_m(0.004, 3.0, 2.5, k, margin)
    assert 3.0 - k * (0.004 - goal) == pytest.approx(2.5 - margin)
    assert release_bound_m(0.004, 2.4, 2.5, k, margin) == 0.004       # already under


def test_cycle_stats_percentiles_and_late_cycles():
    stats = CycleStats(nominal_s=0.005, late_factor=2.0, window=1000)
    rng = np.random.default_rng(1)
    periods = rng.uniform(0.004, 0.006, 990).tolist() + [0.02] * 9 + [0.4]
    late = [stats.add(p) for p in periods]
    assert sum(late) == 10 and stats.late == 10
    recent, total = stats.recent(), stats.total()
    assert recent.cycles == 1000 and recent.late == 10
    assert recent.p50_s == pytest.approx(np.percentile(periods, 50))
    assert recent.p99_s == pytest.approx(np.percentile(periods, 99))
    assert recent.max_s == total.max_s == 0.4
    assert total.p50_s == pytest.approx(recent.p50_s, rel=0.03)
    assert total.p99_s == pytest.approx(recent.p99_s, rel=0.03)
    for p in [0.005] * 1000:                          # the window forgets, the total does not
        stats.add(p)
    assert stats.recent().late == 0 and stats.recent().max_s == 0.005
    assert stats.total().late == 10 and stats.total().max_s == 0.4
    assert not is_late(0.0099, 0.005, 2.0) and is_late(0.0101, 0.005, 2.0)
    assert math.isnan(CycleStats(0.005).recent().p50_s)


def test_every_signal_that_would_end_the_process_takes_the_safe_stop_path():
    stops = set(stop_signals.stop_signals())
    # every asynchronous signal whose default action ends the process
    for name in ('SIGINT', 'SIGTERM', 'SIGHUP', 'SIGQUIT', 'SIGUSR1', 'SIGUSR2', 'SIGALRM',
                 'SIGVTALRM', 'SIGPROF', 'SIGXCPU', 'SIGXFSZ', 'SIGIO', 'SIGPWR'):
        if hasattr(signal, name):
            assert getattr(signal, name) in stops, name
    # not: ignored by default, stops/continues, synchronous faults, uncatchable
    for name in ('SIGPIPE', 'SIGCHLD', 'SIGWINCH', 'SIGURG', 'SIGCONT', 'SIGTSTP', 'SIGSEGV',
                 'SIGBUS', 'SIGFPE', 'SIGILL', 'SIGABRT', 'SIGKILL', 'SIGSTOP'):
        if hasattr(signal, name):
            assert getattr(signal, name) not in stops, name
    assert all(reason for reason in stop_signals.SIGNAL_TABLE.values())

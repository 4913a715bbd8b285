"""The tension controller: its safety contract, and reaching and holding setpoints on the rig."""

from __future__ import annotations

import numpy as np
import pytest

from scan_ros.config import ConfigError
from scan_ros.control.tension_controller import (
    OVER_LIMIT,
    STALE,
    TensionController,
    TensionControllerConfig,
)
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.tension_loop import run_tension_steps, staircase
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig


def sim_rig(**cfg):
    """The shipped simulated rig (paper's model) with cable b slack, on a manual clock."""
    clock = ManualClock()
    cfg.setdefault('cable_slack_m', [0.0, 0.02])
    return SimulatedRig(SimRigConfig(**cfg), clock=clock), clock


def test_paper_protocol_settles_within_band_without_overshoot():
    rig, clock = sim_rig()
    trace = run_tension_steps(rig, clock, TensionController(), staircase(4.0, 0.5),
                              hold_s=1.2)
    assert [s.setpoint_n for s in trace.steps][:3] == [0.5, 1.0, 1.5]
    assert len(trace.steps) == 16
    for step in trace.steps:
        assert step.settle_s < 0.8, step
        assert step.overshoot_n <= 0.2, step
        assert abs(step.final_error_n) <= 0.05, step
    # holding: over the last 0.3 s of every step the cable stays within the band
    t = np.asarray(trace.tension_n).reshape(16, -1)
    sp = np.asarray(trace.setpoint_n).reshape(16, -1)
    assert np.max(np.abs(t[:, -60:] - sp[:, -60:])) <= 0.05


def test_stale_or_missing_reading_never_pulls_further():
    c = TensionController()
    c.reset(0.001)
    goal = c.update(2.0, 0.5, 0.001, 0.005)          # tracking: pulls
    assert goal > 0.001
    held = c.update(2.0, 0.5, 0.0012, 0.005, tension_age_s=1.0)
    assert c.state == STALE and held <= 0.0012 and held <= goal
    assert c.update(2.0, None, 0.0012, 0.005) <= 0.0012
    assert c.update(2.0, float('nan'), 0.0012, 0.005) <= 0.0012
    for _ in range(100):                              # stays held however long it lasts
        assert c.update(4.0, 0.1, 0.0011, 0.005, tension_age_s=0.5) <= 0.0011


def test_over_the_limit_backs_off_and_setpoints_are_clamped():
    cfg = TensionControllerConfig(max_tension_n=5.0, max_setpoint_n=4.5)
    c = TensionController(cfg)
    c.reset(0.004)
    goals = [c.update(8.0, 5.2, 0.004, 0.01) for _ in range(10)]
    assert c.state == OVER_LIMIT
    assert goals[0] < 0.004 and np.all(np.diff(goals) < 0)
    # a setpoint above max_setpoint_n is tracked as max_setpoint_n: at 4.5 N it holds
    c.reset(0.004)
    assert c.update(8.0, 4.5, 0.004, 0.01) == pytest.approx(0.004)


def test_too_much_tension_never_pulls():
    c = TensionController()
    c.reset(0.002)
    c.update(3.0, 1.0, 0.002, 0.005)                  # goal runs ahead of the servo
    goal = c.update(1.0, 1.5, 0.0021, 0.005)          # now above the setpoint
    assert goal <= 0.0021


def test_controller_on_the_rig_stops_pulling_when_the_load_cell_goes_silent():
    rig, clock = sim_rig()
    positions = []

    def unplug_at_half_a_second(t):
        if t >= 0.3 and rig.plugged('cable_a'):
            rig.unplug('cable_a')
            positions.append(rig.displacements_m()[0])

    trace = run_tension_steps(rig, clock, TensionController(), [5.0], hold_s=1.5,
                              on_cycle=unplug_at_half_a_second)
    assert positions, 'the load cell was not unplugged'
    x_unplug = positions[0]
    t = np.asarray(trace.t_s) - trace.t_s[0]
    after = np.asarray(trace.position_m)[t > 0.3 + 0.2]  # stale_after_s = 0.2 s
    # it had been pulling toward 3 N: without readings it pulls at most max_blind_travel_m
    # further, and once the reading is stale it holds
    assert np.all(np.diff(after) <= 1e-12)
    assert after[-1] - x_unplug <= TensionControllerConfig().max_blind_travel_m + 1e-9
    assert rig.tension_n('cable_a') < 3.0


def test_bad_config_is_refused():
    with pytest.raises(ConfigError, match='max_setpoint_n'):
        TensionController(TensionControllerConfig(max_tension_n=4.0, max_setpoint_n=5.0))
    with pytest.raises(ConfigError, match='min_position_m'):
        TensionController(TensionControllerConfig(min_position_m=0.1, max_position_m=0.0))

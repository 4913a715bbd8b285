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
from scan_ros.hardware.sim.backends import SimServoBus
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


def test_late_cycles_and_old_readings_overshoot_at_most_the_margin():
    """Overshoot bounded by design: cycles that stall (0.05 - 0.4 s with no update while the
    servo runs on to its last goal) and readings that arrive 30 - 150 ms after they were
    taken. The goal never leads the position the cable had when the newest reading was
    taken by more than (setpoint + max_overshoot_n - reading) / k (k: the stiffness
    estimate, at least the stick stiffness; past that it only holds), and the true tension
    never passes a step's setpoint by more than max_overshoot_n (+ noise)."""
    rig, clock = sim_rig()
    cfg = TensionControllerConfig()
    controller = TensionController(cfg)
    radius = rig.config.spool_radius_m
    bus = SimServoBus([1], rig=rig)
    bus.open()
    bus.set_torque(True)
    rng = np.random.default_rng(7)
    pending: list[tuple[float, float, float, float]] = []   # (arrives, taken, value, x)
    state = {'next_sample': clock(), 'latest': None}
    peaks: list[float] = []                                  # true tension, every 2.5 ms

    def position() -> float:
        return bus.read_states()[1].position_rad * radius

    def run_for(span: float) -> None:
        """Time passes (the servo moves, the display samples); no control cycle."""
        end = clock() + span
        while clock() < end - 1e-12:
            clock.advance(min(0.0025, end - clock()))
            peaks.append(rig.tension_n('cable_a'))
            if clock() >= state['next_sample']:
                state['next_sample'] += 1.0 / rig.config.display_rate_hz
                pending.append((clock() + rng.uniform(0.03, 0.15), clock(),
                                rig.measured_tension_n('cable_a'), position()))

    controller.reset(position())
    stalls, bound_checks = 0, 0
    overshoots, finals = [], []
    for setpoint in staircase(3.0, 0.75):
        start = rig.tension_n('cable_a')
        direction = 1.0 if setpoint >= start else -1.0
        peaks.clear()
        t_end, last = clock() + 1.5, clock()
        while clock() < t_end:
            if rng.random() < 0.04:
                run_for(rng.uniform(0.05, 0.4))              # the PC stalls
                stalls += 1
            else:
                run_for(0.005)
            for item in [p for p in pending if p[0] <= clock()]:
                pending.remove(item)
                if state['latest'] is None or item[1] > state['latest'][1]:
                    state['latest'] = item
            if state['latest'] is None:
                continue
            _, taken, value, x_taken = state['latest']
            x = position()
            stiffness = controller.bound_stiffness_n_per_m
            held = min(controller.goal_m, x)              # past the bound it may only hold
            goal = controller.update(setpoint, value, x, clock() - last,
                                     tension_age_s=clock() - taken)
            last = clock()
            bus.write_goal_positions({1: goal / radius})
            if controller.state == 'tracking' and setpoint > value:
                allowed = x_taken + (setpoint + cfg.max_overshoot_n - value) / stiffness
                assert goal <= max(allowed, held) + 1e-9
                bound_checks += 1
        overshoots.append(max(0.0, max(direction * (np.asarray(peaks) - setpoint))))
        finals.append(rig.tension_n('cable_a') - setpoint)
        assert abs(finals[-1]) < 0.1, (setpoint, finals)           # and it still tracks
    assert stalls > 20 and bound_checks > 200
    noise = 4 * rig.config.tension_noise_n
    assert max(overshoots) <= cfg.max_overshoot_n + noise, overshoots

"""Protocol step lists and the runner's settle logic (pure, no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scan_ros.config import ConfigError, from_mapping
from scan_ros.experiments.protocols import (
    ProtocolConfig,
    build_steps,
    free_bending_steps,
    levels,
    stiffness_steps,
)
from scan_ros.experiments.runner import (
    ExperimentAbortedError,
    ProtocolRunner,
    RigIO,
    RigNotFollowingError,
    SettleConfig,
    Snapshot,
)


def test_levels_are_inclusive_and_exact():
    assert levels(0.0, 4.0, 0.5) == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    assert levels(0.1, 0.4, 0.05) == [0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4]
    assert levels(0.0, 1.0, 0.3) == [0.0, 0.3, 0.6, 0.9, 1.0]


def test_free_bending_is_the_papers_protocol():
    steps = free_bending_steps(ProtocolConfig())
    a = [s.tensions_n['cable_a'] for s in steps]
    cycle = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 3.5, 3.0, 2.5, 2.0, 1.5, 1.0, 0.5, 0.0]
    assert a == [0.0] + cycle * 3
    assert all(s.tensions_n['cable_b'] == 0.0 for s in steps)
    assert [s.index for s in steps] == list(range(49))
    # rising steps pull the cable (sliding +1), falling ones release it (-1)
    for prev, step in zip(steps, steps[1:], strict=False):
        rising = step.tensions_n['cable_a'] > prev.tensions_n['cable_a']
        assert step.sliding == (1 if rising else -1)
        assert step.direction == ('load' if rising else 'unload')
    assert {s.cycle for s in steps} == {1, 2, 3}
    assert steps[8].label == 'c1_load_4.00N' and steps[-1].label == 'c3_unload_0.00N'


def test_free_bending_configurable_and_checked():
    cfg = from_mapping(ProtocolConfig, {'tension_max_n': 1.0, 'cycles': 1,
                                        'bending_cable': 'cable_b'})
    steps = free_bending_steps(cfg)
    assert [s.tensions_n['cable_b'] for s in steps] == [0.0, 0.5, 1.0, 0.5, 0.0]
    assert all(s.tensions_n['cable_a'] == 0.0 for s in steps)
    with pytest.raises(ConfigError, match='below tension_start_n'):
        free_bending_steps(ProtocolConfig(tension_start_n=2.0, tension_max_n=1.0))
    with pytest.raises(ConfigError, match='not one of'):
        from_mapping(ProtocolConfig, {'protocol': 'wiggle'})


def test_stiffness_series_with_and_without_tension():
    steps = stiffness_steps(ProtocolConfig(protocol='stiffness'))
    assert len(steps) == 2 * 8
    forces = [s.lateral_force_n for s in steps[:8]]
    assert forces == [0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4]
    assert {s.tensions_n['cable_a'] for s in steps[:8]} == {0.0}
    assert {s.tensions_n['cable_a'] for s in steps[8:]} == {2.0}
    assert all(s.prompt for s in steps)
    assert '0.150 N' in steps[2].prompt and '+x' in steps[2].prompt
    flipped = build_steps(ProtocolConfig(protocol='stiffness', force_direction=-1.0,
                                         stiffness_tensions_n=[1.0]))
    assert flipped[1].tip_force_n == (-0.1, 0.0, 0.0) and len(flipped) == 8


class FirstOrderRig(RigIO):
    """A toy plant with a known time constant, on a simulated clock (no sleeping)."""

    def __init__(self, tip_seen=None, tau_s=0.2, noise=0.0, tip_moves=True, abort_at=None):
        self.tip_seen = tip_seen          # t -> False while the camera has lost the tip
        self.last_tip = (None, None)
        self.t = 0.0
        self.tau = tau_s
        self.target = {'cable_a': 0.0, 'cable_b': 0.0}
        self.tension = dict(self.target)
        self.noise = noise
        self.rng = np.random.default_rng(1)
        self.tip_moves = tip_moves
        self.abort_at = abort_at
        self.safe = False
        self.started = []
        self.finished = []
        self.reports = []

    def now(self):
        return self.t

    def wait(self, seconds):
        if self.abort_at is not None and self.t >= self.abort_at:
            raise ExperimentAbortedError()
        self.t += seconds
        k = 1 - math.exp(-seconds / self.tau)
        for c in self.tension:
            self.tension[c] += k * (self.target[c] - self.tension[c])

    def snapshot(self, full=False):
        t = {c: v + self.noise * self.rng.normal() for c, v in self.tension.items()}
        tip = np.array([0.01 * self.tension['cable_a'], 0.0, 0.038])
        model_tip = tip + [0.0004, 0.0, 0.0]
        stamp = self.t if self.tip_moves or self.t < 1 else 0.5
        if self.tip_seen is not None:
            # a lost frame publishes nothing: the newest tip stays the one seen last
            if self.tip_seen(self.t):
                self.last_tip = (tip, stamp)
            tip, stamp = self.last_tip
        return Snapshot(time_s=self.t, tensions_n=t, tension_stamp_s=self.t, tip_m=tip,
                        tip_stamp_s=stamp, model_tip_m=model_tip)

    def set_tensions(self, setpoints_n):
        self.target = dict(setpoints_n)

    def apply_tip_force(self, step):
        pass

    def safe_stop(self):
        self.safe = True
        self.target = {c: 0.0 for c in self.target}

    def step_started(self, step):
        self.started.append(step.label)

    def step_finished(self, step, record):
        self.finished.append(record)

    def progress(self, progress):
        self.reports.append(progress)


def test_runner_waits_for_settling_and_records_every_step():
    cfg = ProtocolConfig(tension_max_n=1.0, cycles=1)
    steps = build_steps(cfg)
    rig = FirstOrderRig(tau_s=0.3)
    settle = SettleConfig(settle_window_s=0.3, min_dwell_s=0.1, tension_tolerance_n=0.02,
                          tension_spread_n=0.05, tip_tolerance_m=1e-3)
    records = ProtocolRunner(steps, rig, settle, clock=lambda: rig.t).run()
    assert [r['label'] for r in records] == [s.label for s in steps] == rig.started
    assert rig.safe
    for step, rec in zip(steps, records, strict=True):
        assert rec['settled']
        assert abs(rec['tension_cable_a_n'] - step.tensions_n['cable_a']) <= 0.02
        # a first-order plant needs ~ln(0.5/0.02)*tau to get within tolerance of a 0.5 N step
        if step.index > 0:
            assert rec['settle_time_s'] >= 0.3 * math.log(0.5 / 0.02) * 0.8
        # window means: the tip follows the mean tension; the model tip is the latest one
        assert rec['tip_x_m'] == pytest.approx(0.01 * rec['tension_cable_a_n'], abs=1e-9)
        assert rec['tip_error_m'] == pytest.approx(0.0004, abs=1e-4)
    # progress: step n of N and a time-left estimate that shrinks
    running = [p for p in rig.reports if p.state == 'running']
    assert [p.step for p in running] == [1, 2, 3, 4, 5] and running[0].steps == 5
    assert running[-1].eta_s < running[1].eta_s
    assert rig.reports[-1].state == 'finished'
    assert 'step 5 of 5' in running[-1].line()


def test_runner_times_out_unsettled_steps_and_flags_them():
    steps = build_steps(ProtocolConfig(tension_max_n=0.5, cycles=1))
    rig = FirstOrderRig(tau_s=0.1, noise=0.2)  # far noisier than the tolerance
    settle = SettleConfig(settle_window_s=0.2, settle_timeout_s=1.0, tension_spread_n=0.05,
                          max_unsettled_in_a_row=0)
    records = ProtocolRunner(steps, rig, settle).run()
    assert len(records) == 3 and not any(r['settled'] for r in records)
    assert all(1.0 <= r['settle_time_s'] < 1.1 for r in records)
    # the record says which criterion failed (the noise is 4x the spread allowed)
    assert all('varies by' in r['settle_problem'] or 'setpoint' in r['settle_problem']
               for r in records)


def test_runner_fails_when_steps_keep_not_settling():
    steps = build_steps(ProtocolConfig())
    rig = FirstOrderRig(tau_s=0.1, noise=0.2)
    settle = SettleConfig(settle_window_s=0.2, settle_timeout_s=0.5, max_unsettled_in_a_row=2)
    runner = ProtocolRunner(steps, rig, settle)
    with pytest.raises(RigNotFollowingError, match='2 steps in a row did not settle'):
        runner.run()
    assert len(runner.records) == 2 and rig.safe and runner.state == 'failed'
    assert rig.reports[-1].state == 'failed'


def test_runner_copes_with_lost_camera_frames():
    """The camera losing the tip now and then (no tip published) still lets steps settle,
    on the frames that were tracked; the record has the tracked tip."""
    steps = build_steps(ProtocolConfig(tension_max_n=1.0, cycles=1))
    rig = FirstOrderRig(tip_seen=lambda t: int(t / 0.1) % 3 != 0, tau_s=0.05)
    settle = SettleConfig(settle_window_s=0.3, settle_timeout_s=3.0, min_dwell_s=0.1,
                          tip_tolerance_m=1e-3)
    records = ProtocolRunner(steps, rig, settle).run()
    assert all(r['settled'] for r in records)
    assert all(r['tip_samples'] >= 3 and math.isfinite(r['tip_x_m']) for r in records)


def test_runner_blames_the_camera_when_the_tip_is_never_tracked():
    steps = build_steps(ProtocolConfig())
    rig = FirstOrderRig(tip_seen=lambda t: False, tau_s=0.05)
    settle = SettleConfig(settle_window_s=0.2, settle_timeout_s=0.5, max_unsettled_in_a_row=2)
    runner = ProtocolRunner(steps, rig, settle)
    with pytest.raises(RigNotFollowingError, match='camera') as info:
        runner.run()
    assert 'servo' not in str(info.value)
    assert all(math.isnan(r['tip_x_m']) and 'tip' in r['settle_problem']
               for r in runner.records)


def test_runner_abort_runs_safe_stop_and_keeps_finished_records():
    steps = build_steps(ProtocolConfig())
    rig = FirstOrderRig(tau_s=0.05, abort_at=3.0)
    runner = ProtocolRunner(steps, rig, SettleConfig(settle_window_s=0.2, min_dwell_s=0.1))
    with pytest.raises(ExperimentAbortedError):
        runner.run()
    assert rig.safe and runner.state == 'aborted'
    assert 0 < len(runner.records) < len(steps)
    assert rig.reports[-1].state == 'aborted'


@pytest.mark.parametrize('sides, expected_deg', [
    ('both', [0, 30, 60, 30, 0, -30, -60, -30, 0]),
    ('positive', [0, 30, 60, 30, 0]),
])
def test_tip_targets_goals_both_ways_on_the_sides_asked(sides, expected_deg):
    cfg = ProtocolConfig(protocol='tip_targets', target_max_rad=math.radians(60),
                         target_step_rad=math.radians(30), target_sides=sides,
                         sinusoid_amplitude_rad=0.0)
    steps = build_steps(cfg)
    for phase in ('open_loop', 'closed_loop'):
        goals = [math.degrees(s.extra['goal_rad']) for s in steps if s.extra['phase'] == phase]
        assert goals == pytest.approx(expected_deg, abs=1e-6)
    with pytest.raises(ConfigError):
        from_mapping(ProtocolConfig, {'protocol': 'tip_targets', 'target_sides': 'negative'})

"""tip_targets end to end on the simulated rig, shortened through the protocol's config.

The whole graph as the demo runs it (bringup: sim rig, tension, servo, camera, model,
shape controller and experiment nodes), the simulated manipulator off the nominal model
(E -10 %, friction x1.5): goals 0 -> 90 -> 0 -> -90 -> 0 deg feedforward only, then the same
goals closed loop, no sinusoid. The closed loop must reach the goals the feedforward misses.
"""

from __future__ import annotations

import math

import pytest


@pytest.fixture(scope='module')
def result(tmp_path_factory):
    from scan_ros.cli.demo import TIP_TARGETS, run_demo
    out = tmp_path_factory.mktemp('tip_targets')
    return run_demo(out, protocol=TIP_TARGETS, run_name='short', say=lambda _t: None,
                    protocol_params={'target_sides': 'both', 'target_max_rad': math.pi / 2,
                                     'target_step_rad': math.pi / 2,
                                     'sinusoid_amplitude_rad': 0.0},
                    settle={'settle_window_s': 0.3, 'settle_timeout_s': 12.0})


def test_the_closed_loop_reaches_the_goals_the_feedforward_misses(result):
    assert result.state == 'finished'
    s = result.summary
    assert s['tip_targets_steps'] == 10
    targets = s['tip_targets']['targets']
    assert {t['phase'] for t in targets} == {'open_loop', 'closed_loop'}
    assert all(t['mode'] == 'feedforward' for t in targets if t['phase'] == 'open_loop')
    # every goal that moved, at the end of its step (settled or, on a busy machine, not
    # yet: the summary's figures count the settled ones only)
    errors = {phase: [t['tip_error_mm'] for t in targets if t['phase'] == phase
                      and t['moved'] and t['goal_rad'] != 0.0] for phase in
              ('open_loop', 'closed_loop')}
    opened, closed = errors['open_loop'], errors['closed_loop']
    table = [(t['label'], t['mode'], t['settled'], t['tip_error_mm']) for t in targets]
    assert len(opened) == len(closed) == 2, table
    # the model alone misses +-90 deg by millimetres on this rig; the loop by far less
    assert min(opened) > 0.5, table
    assert sum(closed) < 0.3 * sum(opened), table
    assert max(closed) < min(opened), table
    assert s['open_loop_tip_error_mm']['count'] >= 2


def test_no_setpoint_at_the_tension_limit_nor_a_strain_above_its_limit(result):
    safety = result.summary['safety']
    assert safety['ok'] and safety['refused_goals'] == 0
    assert 0.5 < safety['max_setpoint_n'] < safety['setpoint_limit_n']
    assert safety['max_predicted_strain'] <= safety['strain_limit']


def test_the_run_is_recorded_and_reported(result):
    topics = result.summary['topics']
    for topic in ('/scan/bending/goal', '/scan/cable/tension_setpoint',
                  '/scan/shape_controller/status', '/scan/camera/tip', '/scan/sim/tip'):
        assert topics.get(topic, 0) > 0, topic
    for name in result.summary['plots']:
        assert (result.report_dir / name).stat().st_size > 0

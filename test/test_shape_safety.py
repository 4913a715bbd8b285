"""The shape controller's safety rules, one test each (scan_ros.control.shape_safety)."""

from __future__ import annotations

import math

import pytest

from scan_ros.control import shape_safety
from scan_ros.model.inverse import UnreachableGoalError


@pytest.mark.parametrize('value', [0.0, 4.2, 8.999999])
def test_rule1_setpoints_below_the_limit_pass(value):
    assert shape_safety.setpoint_problem('cable_a', value, 9.0) is None


@pytest.mark.parametrize('value, words', [(9.0, 'at or above'), (9.5, 'at or above'),
                                          (-0.01, 'negative'), (math.nan, 'not a finite'),
                                          (math.inf, 'not a finite')])
def test_rule1_setpoint_at_or_above_the_limit_or_not_a_number_is_refused(value, words):
    problem = shape_safety.setpoint_problem('cable_b', value, 9.0)
    assert problem is not None and words in problem and 'cable_b' in problem


def test_rule2_predicted_strain_above_the_limit_is_refused():
    assert shape_safety.strain_problem(0.049, 0.05) is None
    assert shape_safety.strain_problem(0.05, 0.05) is None          # reaching it is allowed
    assert 'above' in shape_safety.strain_problem(0.0501, 0.05)
    assert 'unknown' in shape_safety.strain_problem(math.nan, 0.05)


def test_rule3_an_unreachable_goal_gives_its_reason():
    assert shape_safety.goal_problem(None) is None
    error = UnreachableGoalError('beyond the 9 N tension limit', 'tension_limit', (-1.0, 1.0))
    assert shape_safety.goal_problem(error) == ('tension_limit', 'beyond the 9 N tension limit')


def test_check_setpoints_applies_rules_1_and_2_to_everything_sent():
    ok = {'cable_a': 3.0, 'cable_b': 0.0}
    assert shape_safety.check_setpoints(ok, 9.0, 0.01, 0.05) is None
    assert 'cable_a' in shape_safety.check_setpoints({'cable_a': 9.0, 'cable_b': 0.0}, 9.0,
                                                     0.01, 0.05)
    assert 'strain' in shape_safety.check_setpoints(ok, 9.0, 0.06, 0.05)

"""The tabulated reachable shapes the controller works with (scan_ros.control.shape_map)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from scan_ros.control.shape_map import LOADING, UNLOADING, ShapeMap
from scan_ros.model import ScanModel, load_parameters
from scan_ros.model.inverse import InverseModel, UnreachableGoalError


@pytest.fixture(scope='module')
def model():
    return ScanModel(load_parameters())


@pytest.fixture(scope='module')
def shape_map(model):
    return ShapeMap(model, 9.0, 0.0, step_n=0.1)


@pytest.mark.parametrize('deg', [-150.0, -45.0, 20.0, 90.0, 150.0])
@pytest.mark.parametrize('branch', [LOADING, UNLOADING])
def test_interpolation_matches_the_exact_inverse(model, shape_map, deg, branch):
    inverse = InverseModel(model, 9.0)
    angle = math.radians(deg)
    slide = (branch, -branch) if angle > 0 else (-branch, branch)
    exact = inverse.for_angle(angle, inverse.load_case(sliding=slide))
    assert shape_map.u_for_angle(angle, branch) == pytest.approx(exact.u_n, abs=2e-4)
    tip = shape_map.tip_for_angle(angle, branch)
    assert np.linalg.norm(tip - exact.tip_position_m[[0, 2]]) < 5e-6
    # the angle of the exact tip, on the branch it was solved on
    on = shape_map.nearest(exact.tip_position_m, branch)
    assert on.angle_rad == pytest.approx(angle, abs=math.radians(0.01))


def test_the_branches_differ_and_the_nearer_one_is_taken(model, shape_map):
    # at 90 deg the released shape's tip is far from the pulled one's (mm)
    pulled = shape_map.tip_for_angle(math.pi / 2, LOADING)
    released = shape_map.tip_for_angle(math.pi / 2, UNLOADING)
    assert np.linalg.norm(pulled - released) > 5e-4
    assert shape_map.angle_of_tip(released).branch == UNLOADING
    assert shape_map.angle_of_tip(pulled).branch == LOADING


def test_goals_beyond_the_tension_limit_are_refused_not_clipped(shape_map):
    low, high = shape_map.reachable_rad(LOADING)
    shape_map.check_angle(0.99 * high)
    with pytest.raises(UnreachableGoalError) as info:
        shape_map.check_angle(high + 0.01)
    assert info.value.reason == 'tension_limit' and '9 N tension limit' in str(info.value)
    with pytest.raises(UnreachableGoalError):
        shape_map.check_angle(high)                     # the limit itself is excluded
    with pytest.raises(ValueError, match='finite'):
        shape_map.check_angle(math.nan)


def test_a_strain_limited_family_refuses_with_the_strain_reason():
    params = load_parameters().replace(strain_limit=0.01)
    limited = ShapeMap(ScanModel(params), 9.0, 0.0, step_n=0.2)
    low, high = limited.reachable_rad(LOADING)
    assert limited.bounds(LOADING)[1].reason == 'strain_limit'
    assert max(limited.curves[LOADING].strain) <= 0.01 + 1e-9
    with pytest.raises(UnreachableGoalError) as info:
        limited.check_angle(high + 0.05)
    assert info.value.reason == 'strain_limit'


def test_tip_goals_project_onto_the_curve_or_are_refused_beyond_its_end(shape_map):
    on_curve = shape_map.tip_for_angle(1.0, LOADING)
    off = on_curve + np.array([0.0005, 0.0])
    p = shape_map.project_tip(off)
    assert 0.0 < p.distance_m <= 0.0005 + 1e-9
    assert abs(p.angle_rad - 1.0) < 0.05
    end = shape_map.curves[LOADING].tip[-1]
    beyond = end + 3 * (end - shape_map.curves[LOADING].tip[-2])
    with pytest.raises(UnreachableGoalError) as info:
        shape_map.project_tip(beyond)
    assert info.value.reason == 'tension_limit'
    with pytest.raises(ValueError, match='tip'):
        shape_map.project_tip((0.01,))


def test_the_map_pickles_for_a_worker_process(shape_map):
    copy = pickle.loads(pickle.dumps(shape_map))
    assert copy.reachable_rad() == shape_map.reachable_rad()
    assert copy.u_for_angle(0.7, LOADING) == shape_map.u_for_angle(0.7, LOADING)

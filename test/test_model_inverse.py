"""The inverse static model (issue 12 part 1): tensions for an angle or a tip position."""

import math

import numpy as np
import pytest

from scan_ros.model import ScanModel, SolveError, load_parameters
from scan_ros.model.inverse import InverseModel, UnreachableGoalError


@pytest.fixture(scope='module')
def model():
    return ScanModel(load_parameters())


@pytest.fixture(scope='module')
def inverse(model):
    return InverseModel(model, tension_limit_n=10.0)


def forward(model, solution, cold=True):
    case = solution.load_case
    return model.solve(solution.tension_a_n, solution.tension_b_n, tip_force_n=case.tip_force_n,
                       tip_moment_nm=case.tip_moment_nm, sliding=case.sliding)


def assert_same_shape(a, b):
    """Within the forward solver's tolerance (a few 1e-6 rad of bending, 0.1 um of tip)."""
    assert a.bending_angle_rad == pytest.approx(b.bending_angle_rad, abs=1e-5)
    np.testing.assert_allclose(a.joint_angles_rad, b.joint_angles_rad, rtol=0, atol=2e-6)
    np.testing.assert_allclose(a.tip_position_m, b.tip_position_m, rtol=0, atol=1e-7)


def test_tension_sensitivity_matches_finite_differences(model):
    shape = model.solve(4.0, 0.7, tip_force_n=(0.05, 0.0, -0.02), sliding=(1.0, -1.0))
    sens = model.tension_sensitivity(shape)
    h = 1e-4
    for q in range(2):
        up, down = [4.0, 0.7], [4.0, 0.7]
        up[q] += h
        down[q] -= h
        s_up, s_down = (model.solve(*t, tip_force_n=(0.05, 0.0, -0.02), sliding=(1.0, -1.0))
                        for t in (up, down))
        fd_angle = (s_up.bending_angle_rad - s_down.bending_angle_rad) / (2 * h)
        fd_tip = (s_up.tip_position_m - s_down.tip_position_m) / (2 * h)
        assert sens.angle_per_n[q] == pytest.approx(fd_angle, rel=1e-5)
        np.testing.assert_allclose(sens.tip_per_n[q], fd_tip, rtol=0, atol=1e-7)
    approx = model.tension_sensitivity(shape, exact=False)
    np.testing.assert_allclose(approx.angle_per_n, sens.angle_per_n, rtol=0.05)
    with pytest.raises(SolveError, match='solved by this model'):
        ScanModel(model.params).tension_sensitivity(shape)


@pytest.mark.parametrize('degrees', [0.0, 5.0, 45.0, 90.0, 172.0, 220.0, -30.0, -172.0])
def test_angle_goal_round_trip(model, inverse, degrees):
    goal = math.radians(degrees)
    solution = inverse.for_angle(goal)
    assert abs(solution.bending_angle_rad - goal) <= inverse.angle_tol_rad
    # the antagonist stays at the pretension (0 N); the agonist is the cable on the goal side
    if degrees > 0:
        assert solution.tension_b_n == 0.0 and 0.0 < solution.tension_a_n < 10.0
        assert solution.agonist == 'a'
    elif degrees < 0:
        assert solution.tension_a_n == 0.0 and 0.0 < solution.tension_b_n < 10.0
    # a forward solve from the straight shape with those tensions gives the same shape
    assert_same_shape(forward(model, solution), solution.shape)


def test_paper_figure_seven_newtons_inverts_to_seven_newtons(model, inverse):
    angle = model.solve(7.0).bending_angle_rad
    assert inverse.for_angle(angle).tension_a_n == pytest.approx(7.0, abs=1e-5)


def test_pretension_tip_load_and_friction_direction(model, inverse):
    goal = math.radians(100.0)
    loose = inverse.for_angle(goal)
    case = inverse.load_case(pretension_n=1.5)
    tight = inverse.for_angle(goal, case)
    assert tight.tension_b_n == 1.5 and tight.tension_a_n > loose.tension_a_n + 1.0
    assert_same_shape(forward(model, tight), tight.shape)
    # releasing the cables reverses the knot friction: less tension holds the same bend
    released = inverse.for_angle(goal, inverse.load_case(sliding=-1.0))
    assert released.tension_a_n < loose.tension_a_n - 0.1
    assert_same_shape(forward(model, released), released.shape)
    # a lateral tip force toward -x needs more pull; per-cable friction directions work too
    unloaded = inverse.for_angle(goal, inverse.load_case(0.5, sliding=(1.0, -1.0)))
    loaded = inverse.for_angle(goal, inverse.load_case(0.5, (-0.05, 0.0, 0.0),
                                                       sliding=(1.0, -1.0)))
    assert loaded.tension_a_n > unloaded.tension_a_n + 0.1
    assert_same_shape(forward(model, loaded), loaded.shape)


def test_warm_start_follows_a_ramp_and_matches_cold(inverse):
    case = inverse.load_case(0.3)
    previous, solves = None, []
    for degrees in np.arange(-120.0, 121.0, 7.5):
        warm = inverse.for_angle(math.radians(degrees), case, initial=previous)
        cold = inverse.for_angle(math.radians(degrees), case)
        assert warm.tension_a_n == pytest.approx(cold.tension_a_n, abs=5e-5)
        assert warm.tension_b_n == pytest.approx(cold.tension_b_n, abs=5e-5)
        solves.append(warm.solves)
        previous = warm
    assert max(solves) <= 3 and np.mean(solves) <= 2.5


def test_tension_limit_bounds_the_reachable_angles(model, inverse):
    case = inverse.load_case()
    low, high = inverse.reachable(case)
    assert high.reason == low.reason == 'tension_limit'
    assert high.angle_rad == pytest.approx(model.solve(10.0).bending_angle_rad, abs=1e-6)
    assert low.angle_rad == pytest.approx(model.solve(0.0, 10.0).bending_angle_rad, abs=1e-6)
    near = inverse.for_angle(high.angle_rad - 1e-4)
    assert near.tension_a_n < 10.0                       # strictly below the limit
    with pytest.raises(UnreachableGoalError) as info:
        inverse.for_angle(high.angle_rad)                # needs exactly the limit: refused
    assert info.value.reason == 'tension_limit' and 'tension limit' in str(info.value)
    assert len(str(info.value).splitlines()) == 1
    with pytest.raises(UnreachableGoalError, match='cable b'):
        inverse.for_angle(math.radians(-300.0))
    assert info.value.reachable_rad == (low.angle_rad, high.angle_rad)


def test_strain_limit_bounds_the_reachable_angles():
    params = load_parameters().replace(strain_limit=0.015)
    model = ScanModel(params)
    inverse = InverseModel(model, tension_limit_n=10.0)
    low, high = inverse.reachable(inverse.load_case())
    assert high.reason == 'strain_limit' and low.reason == 'strain_limit'
    edge = inverse.for_angle(high.angle_rad)             # the limit itself is allowed
    assert edge.peak_strain <= 0.015
    assert forward(model, edge).max_peak_strain == pytest.approx(0.015, abs=1e-5)
    with pytest.raises(UnreachableGoalError) as info:
        inverse.for_angle(high.angle_rad + math.radians(1.0))
    assert info.value.reason == 'strain_limit' and 'strain limit' in str(info.value)


def nearest_on_curve(model, goal, case, steps=4001):
    """Brute force: the nearest forward tip over a fine sweep of both agonists."""
    best = (math.inf, None)
    shape = None
    for u in np.linspace(0.0, 9.999, steps):
        shape = model.solve(case.pretension_n + u, case.pretension_n, sliding=case.sliding,
                            initial=shape)
        best = min(best, (float(np.linalg.norm(shape.tip_position_m - goal)), u))
    shape = None
    for u in np.linspace(0.0, 9.999, steps):
        shape = model.solve(case.pretension_n, case.pretension_n + u, sliding=case.sliding,
                            initial=shape)
        best = min(best, (float(np.linalg.norm(shape.tip_position_m - goal)), -u))
    return best


def test_tip_goal_on_the_curve_is_reached(model, inverse):
    target = model.solve(3.3).tip_position_m
    solution = inverse.for_tip(target[[0, 2]])
    assert solution.tension_a_n == pytest.approx(3.3, abs=1e-4)
    assert solution.projection_distance_m < 1e-7
    assert_same_shape(forward(model, solution), solution.shape)


@pytest.mark.parametrize('goal', [(0.030, 0.0, 0.020), (-0.025, 0.0, 0.030),
                                  (0.020, 0.002, 0.035), (0.0, 0.0, 0.050),
                                  (0.050, 0.0, 0.050)])
def test_tip_goal_off_the_curve_is_projected(model, inverse, goal):
    goal = np.array(goal)
    case = inverse.load_case()
    solution = inverse.for_tip(goal, case)
    best, u = nearest_on_curve(model, goal, case, steps=801)
    # the projection is the global nearest point (the sweep is only as fine as its steps)
    assert solution.projection_distance_m <= best + 1e-7
    assert solution.projection_distance_m == pytest.approx(
        float(np.linalg.norm(solution.tip_position_m - goal)), abs=1e-12)
    assert abs(solution.u_n - u) < 0.05
    # orthogonal: no tangential component of the offset left (unless at the kink u = 0)
    if solution.u_n != 0.0:
        side = 0 if solution.u_n > 0 else 1
        tangent = model.tension_sensitivity(solution.shape).tip_per_n[side]
        offset = solution.tip_position_m - goal
        assert abs(np.dot(offset, tangent)) / np.linalg.norm(tangent) < 1e-7
    assert_same_shape(forward(model, solution), solution.shape)


def test_tip_goal_beyond_the_limits_is_refused(inverse):
    with pytest.raises(UnreachableGoalError) as info:
        inverse.for_tip((0.010, 0.0))        # near the base: the curve gets there past 10 N
    assert info.value.reason == 'tension_limit' and 'beyond' in str(info.value)


def test_bad_arguments_are_one_line_value_errors(model, inverse):
    for call in (lambda: inverse.load_case(pretension_n=-1.0),
                 lambda: inverse.load_case(pretension_n=10.0),
                 lambda: inverse.load_case(sliding=0.5),
                 lambda: inverse.load_case(tip_force_n=(0.0, math.nan, 0.0)),
                 lambda: inverse.for_angle(math.inf),
                 lambda: inverse.for_tip((0.01,)),
                 lambda: InverseModel(model, tension_limit_n=0.0)):
        with pytest.raises(ValueError) as info:
            call()
        assert len(str(info.value).splitlines()) == 1

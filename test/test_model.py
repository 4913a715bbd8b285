"""The static model against the paper's figures and closed-form checks (issue 2)."""

import math

import numpy as np
import pytest

from scan_ros.model import ParameterError, ScanModel, SolveError, load_parameters
from scan_ros.model.beam import elliptical_inertia, rectangular_inertia
from scan_ros.model.calibration import calibrate, paper_protocol, simulate_samples
from scan_ros.model.joint import (
    closed_form_stiffness,
    crossing_fractions,
    joint_equilibrium,
    joint_geometry,
    solve_joint,
)


@pytest.fixture(scope='module')
def params():
    return load_parameters()


@pytest.fixture(scope='module')
def model(params):
    return ScanModel(params)


def test_seven_newtons_bend_about_172_degrees(model):
    shape = model.solve(7.0)
    assert abs(math.degrees(shape.bending_angle_rad) - 172.0) <= 2.0   # the shipped fit
    assert shape.tip_position_m[0] > 0  # cable a bends toward +x
    # friction: tension falls from the base to the tip, monotonically
    seg = shape.segment_tensions_n[0]
    assert seg[0] < 7.0 and np.all(np.diff(seg) < 0)


@pytest.mark.parametrize('force, measured_mm', [(0.3, 23.87), (0.4, 26.61)])
def test_lateral_tip_force_matches_paper(model, force, measured_mm):
    """The paper's tip displacement (Sec. III-C): how far the tip moves along the force."""
    straight = model.solve(0.0).tip_position_m
    shape = model.solve(0.0, tip_force_n=(force, 0.0, 0.0))
    moved = shape.tip_position_m - straight
    assert moved[2] < 0                                # it also drops (not part of it)
    assert abs(moved[0] * 1e3 - measured_mm) <= 0.05 * measured_mm


def test_no_load_is_straight(model, params):
    shape = model.solve(0.0)
    expected = params.base_height_m + params.sections * (params.backbone_height_m
                                                         + params.disk_height_m)
    np.testing.assert_allclose(shape.tip_position_m, [0.0, 0.0, expected], atol=1e-12)
    assert shape.bending_angle_rad == 0.0
    np.testing.assert_allclose(shape.cable_lengths_m, model.straight_cable_lengths_m)


def test_small_moment_stiffness_is_sum_of_ei_over_l(params):
    g = joint_geometry(params)
    assert np.allclose(crossing_fractions(g), 0.5, atol=0.005)  # Table I beams cross mid-length
    sum_ei_l = float(np.sum(g.bending_stiffness / g.length))
    assert closed_form_stiffness(g) == pytest.approx(sum_ei_l, rel=1e-4)
    moment = 1e-5
    theta = solve_joint(g, [0.0, 0.0, moment])[0, 2]
    assert moment / theta == pytest.approx(sum_ei_l, rel=2e-3)


def test_whole_manipulator_small_moment_is_series_of_joints(params, model):
    g = joint_geometry(params)
    moment = 2e-5
    shape = model.solve(0.0, tip_moment_nm=moment)
    k = closed_form_stiffness(g)
    np.testing.assert_allclose(shape.joint_angles_rad, moment / k, rtol=3e-3)


def test_elliptical_inertia_eq11(params):
    outer, inner = params.tubes
    rect = rectangular_inertia(0.4e-3, 0.15e-3)
    i1 = elliptical_inertia(outer.outer_radius_m, outer.inner_radius_m, 0.4e-3, outer.tilt_rad,
                            params.backbone_height_m)
    i2 = elliptical_inertia(inner.outer_radius_m, inner.inner_radius_m, 0.4e-3, inner.tilt_rad,
                            params.backbone_height_m)
    # oblique cuts through a curved wall are a little stiffer than the flat strip
    assert i1 / rect == pytest.approx(1.023, abs=0.005)
    assert i2 / rect == pytest.approx(1.081, abs=0.005)


def test_joint_jacobian_matches_finite_differences(params):
    g = joint_geometry(params)
    pose = np.array([[1e-5, -2e-5, 0.1], [2e-6, 3e-5, -0.2]])
    load = np.zeros((2, 3))
    res, jac, _ = joint_equilibrium(g, pose, load)
    h = np.array([1e-9, 1e-9, 1e-6])
    for col in range(3):
        up, down = pose.copy(), pose.copy()
        up[:, col] += h[col]
        down[:, col] -= h[col]
        numeric = (joint_equilibrium(g, up, load, jacobian=False)[0]
                   - joint_equilibrium(g, down, load, jacobian=False)[0]) / (2 * h[col])
        scale = np.abs(numeric).max(axis=1, keepdims=True)
        assert np.all(np.abs(jac[:, :, col] - numeric) <= 1e-5 * scale + 1e-9)


def test_antagonistic_cables(model):
    a = model.solve(3.0, 0.0)
    b = model.solve(0.0, 3.0)
    # the planar CAFP is not mirror-symmetric (beta and w differ), so only nearly opposite
    assert b.bending_angle_rad == pytest.approx(-a.bending_angle_rad, rel=0.01)
    both = model.solve(3.0, 3.0)
    assert abs(both.bending_angle_rad) < 0.01 * a.bending_angle_rad
    net = model.solve(4.0, 1.0)
    assert 0 < net.bending_angle_rad < model.solve(4.0, 0.0).bending_angle_rad


def test_friction_hysteresis_releasing_bends_further(model):
    pulling = model.solve(3.0, sliding=1.0)
    releasing = model.solve(3.0, sliding=-1.0)
    assert releasing.bending_angle_rad > pulling.bending_angle_rad
    assert np.all(np.diff(releasing.segment_tensions_n[0]) > 0)


def test_cable_a_path_shortens_as_it_bends(model):
    shape = model.solve(2.0)
    change = shape.cable_lengths_m - model.straight_cable_lengths_m
    assert change[0] < 0 < change[1]


def test_tip_force_carried_through_deformed_chain(model):
    # a lateral force on a bent manipulator: the moment arm is the deformed one
    bent = model.solve(2.0)
    pushed = model.solve(2.0, tip_force_n=(-0.1, 0.0, 0.0), initial=bent)
    assert pushed.tip_position_m[0] < bent.tip_position_m[0]
    # out-of-plane force is carried rigidly by the planar model
    side = model.solve(2.0, tip_force_n=(0.0, 0.2, 0.0))
    np.testing.assert_allclose(side.tip_position_m, bent.tip_position_m, atol=1e-9)


def test_peak_strain_grows_with_bending_and_is_about_theta_t_over_2l(params, model):
    shape = model.solve(1e-5 / params.cable_radius_m)    # a 0.01 N mm moment: small angles
    g = joint_geometry(params)
    theta = shape.joint_angles_rad[0]
    nominal = max(theta * g.t_over_l / 2)
    assert shape.peak_strain[0] == pytest.approx(nominal, rel=0.15)
    assert model.solve(6.0).max_peak_strain > model.solve(3.0).max_peak_strain


def test_scan_bends_further_than_rectangular_notch(params):
    moment = 9e-3
    scan = ScanModel(params).solve(tip_moment_nm=moment)
    rect = ScanModel(params.replace(design='rectangular')).solve(tip_moment_nm=moment)
    assert scan.bending_angle_rad > 1.15 * rect.bending_angle_rad


def test_literal_two_pivots_doubles_stiffness(params):
    one = closed_form_stiffness(joint_geometry(params))
    two = closed_form_stiffness(joint_geometry(params.replace(pivots_per_joint=2)))
    assert two == pytest.approx(2 * one)


def test_warm_start_gives_the_same_answer(model):
    cold = model.solve(5.0)
    warm = model.solve(5.0, initial=model.solve(4.9))
    np.testing.assert_allclose(warm.tip_position_m, cold.tip_position_m, atol=1e-7)


def test_bad_inputs_raise_one_line_errors(model, params):
    with pytest.raises(SolveError, match='>= 0 N'):
        model.solve(-1.0)
    with pytest.raises(SolveError, match='did not converge'):
        model.solve(1e6)                       # far past anything physical
    for sliding in (0.5, 0.0, (1.0, 2.0), (1.0, 1.0, 1.0), 'x'):
        with pytest.raises(SolveError, match='sliding must be'):
            model.solve(1.0, sliding=sliding)
    with pytest.raises(ParameterError, match='cannot assemble'):
        params.replace(backbone_height_m=3e-3)
    with pytest.raises(ParameterError, match='friction'):
        params.replace(friction_coefficient=1.5)


def test_calibration_recovers_modulus_and_friction(params):
    truth = params.replace(youngs_modulus_pa=60e9, friction_coefficient=0.1)
    samples = simulate_samples(ScanModel(truth), paper_protocol(4.0, 0.5, 3),
                               noise_m=0.2e-3, seed=3)
    assert len(samples) == 51
    result = calibrate(samples, params)
    assert result.youngs_modulus_pa == pytest.approx(60e9, rel=0.03)
    assert abs(result.friction_coefficient - 0.1) <= 0.015
    assert result.mean_tip_error_m < 0.5e-3 < np.mean(result.initial_tip_errors_m)


def test_shipped_parameters_are_the_fit_to_the_papers_points(params):
    """config/paper_points.csv (172 deg at 7 N, 23.87 / 26.61 mm at 0.3 / 0.4 N) fitted over
    E and the cable radius, friction kept at the paper's 0.08, gives the shipped set."""
    from scan_ros.config import config_path
    from scan_ros.model.calibration import read_samples_csv
    samples = read_samples_csv(config_path('paper_points.csv'))
    start = params.replace(youngs_modulus_pa=67e9, cable_radius_m=1.33e-3)
    result = calibrate(samples, start, fit=('youngs_modulus', 'cable_radius'))
    assert result.free == ()
    assert result.youngs_modulus_pa == pytest.approx(params.youngs_modulus_pa, rel=0.005)
    assert result.cable_radius_m == pytest.approx(params.cable_radius_m, rel=0.005)
    assert math.degrees(result.angle_errors_rad.max()) < 0.05
    measured = np.array([s.tip_displacement_m for s in samples[1:]])
    assert np.all(result.displacement_errors_m / measured < 0.05)
    # friction too: one angle cannot tell friction from radius, and the fit says so
    three = calibrate(samples, start, fit=('youngs_modulus', 'friction', 'cable_radius'))
    assert set(three.free) == {'friction', 'cable_radius'}


def test_calibration_fits_mixed_free_bending_and_lateral_force_samples(params):
    """Tips under cable tension and under a lateral tip force, in one fit over E, mu, r."""
    from scan_ros.model.calibration import Sample
    truth = ScanModel(params.replace(youngs_modulus_pa=80e9, friction_coefficient=0.12,
                                     cable_radius_m=1.8e-3))
    samples = simulate_samples(truth, paper_protocol(4.0, 1.0, 1), noise_m=0.0)
    rng = np.random.default_rng(5)
    for force in (0.1, 0.2, 0.3, 0.4):
        tip = truth.solve(0.0, tip_force_n=(force, 0.0, 0.0)).tip_position_m
        samples.append(Sample(0.0, 0.0, float(tip[0] + rng.normal(0, 2e-5)),
                              float(tip[2] + rng.normal(0, 2e-5)), 1.0, tip_force_x_n=force))
    result = calibrate(samples, params, fit=('youngs_modulus', 'friction', 'cable_radius'))
    assert result.free == ()
    assert result.youngs_modulus_pa == pytest.approx(80e9, rel=0.01)
    assert result.cable_radius_m == pytest.approx(1.8e-3, rel=0.01)
    assert result.friction_coefficient == pytest.approx(0.12, abs=0.005)
    assert result.tip_errors_m.max() < 0.1e-3
    assert result.summary()['samples'] == len(samples)


def test_the_other_reading_of_the_lateral_figure(params):
    """docs/model.md: read as the in-plane distance the tip moves, the paper's lateral figures
    would need E = 100.9 GPa and a 2.045 mm cable radius; the shipped set (fitted to the
    displacement along the force) moves the tip 10-12 % further than that in the plane."""
    def moved(p, force):
        model = ScanModel(p)
        return model.solve(0.0, tip_force_n=(force, 0.0, 0.0)).tip_position_m - \
            model.solve(0.0).tip_position_m

    other = params.replace(youngs_modulus_pa=100.9e9, cable_radius_m=2.045e-3)
    bend = math.degrees(ScanModel(other).solve(7.0).bending_angle_rad)
    assert bend == pytest.approx(172, abs=0.1)
    for force, paper_mm, shipped_excess in ((0.3, 23.87, 0.103), (0.4, 26.61, 0.117)):
        assert np.linalg.norm(moved(other, force)) * 1e3 == pytest.approx(paper_mm, rel=0.02)
        in_plane = np.linalg.norm(moved(params, force)) * 1e3
        assert in_plane / paper_mm - 1 == pytest.approx(shipped_excess, abs=0.01)

"""The online estimate of E and the knot friction (scan_ros.control.shape_estimator)."""

from __future__ import annotations

import math

import pytest

from scan_ros.control.shape_estimator import PairSample, ShapeEstimator, refit_map
from scan_ros.model import ScanModel, load_parameters

NOMINAL = load_parameters()
TRUTH = NOMINAL.replace(youngs_modulus_pa=NOMINAL.youngs_modulus_pa * 0.9,
                        friction_coefficient=NOMINAL.friction_coefficient * 1.5)


def pairs(tensions, params=TRUTH, tip_error_m=0.0, pretension_n=0.0, side=1.0):
    """Loading-branch pairs: the agonist (cable a, or b for ``side`` -1) pulled, the
    antagonist held at ``pretension_n`` and paid out."""
    model, shape, out = ScanModel(params), None, []
    for t in tensions:
        ta, tb = (t, pretension_n) if side > 0 else (pretension_n, t)
        shape = model.solve(ta, tb, sliding=(side, -side), initial=shape)
        x, _, z = shape.tip_position_m
        out.append(PairSample(ta, tb, x + tip_error_m, z, 1.0, shape.bending_angle_rad))
    return out


def test_settled_pairs_give_back_the_true_modulus_and_friction():
    estimator = ShapeEstimator(NOMINAL)
    ready = [estimator.add(p) for p in pairs([1.0, 2.2, 3.3, 4.5, 5.7])]
    assert ready[-1] and not ready[0]                 # three samples needed
    estimate = estimator.fit()
    assert estimate is not None, estimator.last_problem
    assert estimate.youngs_modulus_pa == pytest.approx(TRUTH.youngs_modulus_pa, rel=0.01)
    assert estimate.friction_coefficient == pytest.approx(TRUTH.friction_coefficient, abs=0.005)
    assert estimate.mean_residual_m < 1e-5
    assert estimate.fitted == ('youngs_modulus', 'friction')


@pytest.mark.parametrize('side', [1.0, -1.0])
def test_with_a_taut_antagonist_its_own_friction_is_fitted_the_way_it_slides(side):
    # a taut antagonist is paid out while the agonist is pulled: fitted as if it were pulled
    # too, its knots' friction would come out with the wrong sign and bias E and friction
    estimator = ShapeEstimator(NOMINAL)
    for p in pairs([1.5, 2.7, 3.9, 5.1, 6.3], pretension_n=0.5, side=side):
        estimator.add(p)
    estimate = estimator.fit()
    assert estimate is not None, estimator.last_problem
    assert estimate.youngs_modulus_pa == pytest.approx(TRUTH.youngs_modulus_pa, rel=0.01)
    assert estimate.friction_coefficient == pytest.approx(TRUTH.friction_coefficient, abs=0.005)
    assert estimate.mean_residual_m < 1e-5


def test_a_pair_the_knots_held_from_a_higher_tension_is_dropped():
    good = pairs([1.0, 2.2, 3.3, 4.5])
    bad = pairs([3.9], tip_error_m=1e-3)               # the tip 1 mm off its tension's shape
    estimator = ShapeEstimator(NOMINAL)
    for p in good[:2] + bad + good[2:]:
        estimator.add(p)
    estimate = estimator.fit()
    assert estimate is not None, estimator.last_problem
    assert estimate.samples == 4
    assert estimate.youngs_modulus_pa == pytest.approx(TRUTH.youngs_modulus_pa, rel=0.01)


def test_only_e_is_fitted_until_a_sample_is_bent_far_enough_for_the_friction():
    stiffer = NOMINAL.replace(youngs_modulus_pa=NOMINAL.youngs_modulus_pa * 0.9)
    estimator = ShapeEstimator(NOMINAL, friction_min_rad=1.9)
    for p in pairs([1.0, 2.2, 3.3], stiffer):          # up to ~95 deg
        estimator.add(p)
    low = estimator.fit()
    assert low is not None and low.fitted == ('youngs_modulus',), estimator.last_problem
    assert low.friction_coefficient == NOMINAL.friction_coefficient
    assert low.youngs_modulus_pa == pytest.approx(stiffer.youngs_modulus_pa, rel=0.01)
    estimator.add(pairs([4.5], stiffer)[0])            # ~120 deg
    assert estimator.fit().fitted == ('youngs_modulus', 'friction')


def test_an_outlier_is_dropped_even_when_the_mean_error_is_small():
    good = pairs([1.0, 2.2, 3.3, 4.5, 5.0, 5.5])
    odd = pairs([2.8], tip_error_m=6e-5)                # 60 um off: under the mean limit
    estimator = ShapeEstimator(NOMINAL)
    for p in good[:3] + odd + good[3:]:
        estimator.add(p)
    estimate = estimator.fit()
    assert estimate is not None and estimate.samples == 6
    assert estimate.friction_coefficient == pytest.approx(TRUTH.friction_coefficient, abs=0.005)


def test_bad_samples_and_unusable_fits_leave_the_estimate_alone():
    estimator = ShapeEstimator(NOMINAL)
    assert not estimator.add(PairSample(math.nan, 0.0, 0.01, 0.04, 1.0, 0.5))
    assert 'non-finite' in estimator.last_problem
    assert estimator.fit() is None and 'needed' in estimator.last_problem
    # tips no parameter set explains (scattered by millimetres) are not taken
    scattered = [PairSample(p.tension_a_n, 0.0, p.tip_x_m + (3e-3 if i % 2 else -3e-3),
                            p.tip_z_m, 1.0, p.angle_rad)
                 for i, p in enumerate(pairs([1.0, 2.0, 3.0]))]
    for p in scattered:
        estimator.add(p)
    assert estimator.fit() is None
    assert estimator.estimate is None and estimator.last_problem


def test_refit_map_tabulates_only_a_changed_model():
    window = pairs([1.0, 2.2, 3.3, 4.5])
    estimate, shape_map, problem = refit_map(NOMINAL, window, NOMINAL, 9.0, 0.0, 0.3)
    assert problem == '' and shape_map is not None
    assert shape_map.params.youngs_modulus_pa == estimate.youngs_modulus_pa
    again, none, _ = refit_map(NOMINAL, window, estimate.params, 9.0, 0.0, 0.3)
    assert again is not None and none is None

"""The fast static solve: pinned to equilibria recorded before it, exact Jacobian, warm starts.

``data/model_reference.json`` holds equilibria of the model as it was before the speed work
(scan_ros/model at commit 6ce603f): for each load case the pose, polished by Newton's method
on that code's residual to about 1e-7 of the tolerance, and what that code output there.
The solver stops once the residual is within its tolerance, which bounds results to about
1e-7 relative, so the pins are two: the recorded pose must be an equilibrium of today's
equations, returned at once with the same outputs to 1e-9; and a solve from the straight
shape (or warm-started along a ramp) must land on it within the tolerance.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from scan_ros.model import ScanModel, Shape, SolveError, load_parameters, parameters_from_mapping
from scan_ros.model.joint import JointBatch, joint_equilibrium, joint_geometry

DATA = json.loads((Path(__file__).parent / 'data' / 'model_reference.json').read_text())
CASES = DATA['cases']
OUTPUTS = ('bending_angle_rad', 'tip_position_m', 'positions_m', 'joint_angles_rad',
           'joint_offsets_m', 'segment_tensions_n', 'peak_strain', 'cable_lengths_m')


def case_id(case: dict) -> str:
    return case['variant'] + ':' + ','.join(f'{k}={v}' for k, v in case['loads'].items())


@pytest.fixture(scope='module')
def models() -> dict:
    base = parameters_from_mapping(DATA['parameters'])
    return {name: ScanModel(base.replace(**changes))
            for name, changes in DATA['variants'].items()}


@pytest.fixture(scope='module')
def model() -> ScanModel:
    return ScanModel(load_parameters())


def pose_only(angles, offsets) -> Shape:
    """A Shape with nothing but a pose (as a caller might rebuild one), no solver state."""
    angles = np.asarray(angles, dtype=float)
    n = angles.size
    return Shape(joint_angles_rad=angles, joint_offsets_m=np.asarray(offsets, dtype=float),
                 frames=np.zeros((n + 1, 4, 4)), segment_tensions_n=np.zeros((2, 1)),
                 peak_strain=np.zeros(n), cable_lengths_m=np.zeros(2))


def relative(value, reference) -> float:
    """Largest difference relative to the largest reference entry (absolute if all zero)."""
    value, reference = np.asarray(value, dtype=float), np.asarray(reference, dtype=float)
    assert value.shape == reference.shape
    scale = float(np.max(np.abs(reference)))
    return float(np.max(np.abs(value - reference))) / (scale if scale > 0.0 else 1.0)


def assert_near_reference(shape: Shape, case: dict) -> None:
    """Within what the solver's tolerance allows (about 2e-7 rad per joint, 0.2 um tip)."""
    assert abs(shape.bending_angle_rad - case['bending_angle_rad']) <= 2e-6
    np.testing.assert_allclose(shape.joint_angles_rad, case['joint_angles_rad'], rtol=0,
                               atol=1e-6)
    np.testing.assert_allclose(shape.tip_position_m, case['tip_position_m'], rtol=0, atol=2e-8)
    np.testing.assert_allclose(shape.segment_tensions_n, case['segment_tensions_n'],
                               rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(shape.peak_strain, case['peak_strain'], rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize('case', CASES, ids=case_id)
def test_recorded_equilibrium_is_reproduced_to_1e9(models, case):
    model = models[case['variant']]
    shape = model.solve(**case['loads'],
                        initial=pose_only(case['joint_angles_rad'], case['joint_offsets_m']))
    assert shape.iterations == 1 and shape.residual < 1e-3   # an equilibrium as it stands
    for key in OUTPUTS:
        assert relative(getattr(shape, key), case[key]) <= 1e-9, key


@pytest.mark.parametrize('case', CASES, ids=case_id)
def test_cold_solve_lands_on_recorded_equilibrium(models, case):
    shape = models[case['variant']].solve(**case['loads'])
    assert shape.residual <= 1.0
    assert_near_reference(shape, case)


def test_warm_starts_from_other_shapes_land_on_the_same_equilibrium(models):
    case = CASES[0]
    model = models['scan']
    near = model.solve(case['loads']['tension_a_n'] - 0.3)
    # same model: its solver state; another model: only the pose; other size: ignored
    other = ScanModel(model.params)
    small = ScanModel(model.params.replace(sections=10))
    for initial in (near, other.solve(6.5), small.solve(6.5),
                    pose_only(near.joint_angles_rad, near.joint_offsets_m)):
        assert_near_reference(model.solve(**case['loads'], initial=initial), case)


def ramp(model: ScanModel, tensions, **kwargs) -> list[Shape]:
    shapes, shape = [], None
    for tension in tensions:
        shape = model.solve(tension, initial=shape, **kwargs)
        shapes.append(shape)
    return shapes


def test_ramp_warm_starts_match_cold_solves_and_mostly_take_one_evaluation(model):
    up = np.arange(0, 141) * 0.05          # the benchmark's ramp, 0 -> 7 N by 0.05 N
    shapes = ramp(model, up)
    single = sum(s.iterations == 1 for s in shapes[5:])
    assert single >= 0.9 * len(shapes[5:])      # the extrapolated path converges at once
    for i in (3, 40, 100, 140):
        cold = model.solve(up[i])
        assert abs(shapes[i].bending_angle_rad - cold.bending_angle_rad) <= 2e-6
        np.testing.assert_allclose(shapes[i].tip_position_m, cold.tip_position_m, atol=2e-8)
    # releasing from the top: friction reverses (a jump the extrapolation must not use)
    down, shape = [], shapes[-1]
    for tension in up[::-1][1:]:
        shape = model.solve(tension, sliding=-1.0, initial=shape)
        down.append(shape)
    for i in (0, 1, 2, 50, 139):
        cold = model.solve(up[::-1][1:][i], sliding=-1.0)
        assert abs(down[i].bending_angle_rad - cold.bending_angle_rad) <= 2e-6


@pytest.mark.parametrize('kwargs, steps', [
    ({'tension_b_n': 1.0, 'sliding': (1.0, -1.0)}, np.arange(0, 41) * 0.1),
    ({'tip_force_n': (0.05, 0.0, 0.0)}, np.arange(0, 41) * 0.1),
    ({}, [0.0, 0.5, 1.0, 1.5, 2.5, 3.0, 3.2, 4.0, 3.5, 3.0, 1.0]),   # uneven, reversing
])
def test_other_ramps_match_cold_solves(model, kwargs, steps):
    shapes = ramp(model, steps, **kwargs)
    for tension, shape in zip(steps, shapes, strict=True):
        cold = model.solve(tension, **kwargs)
        assert abs(shape.bending_angle_rad - cold.bending_angle_rad) <= 2e-6
        np.testing.assert_allclose(shape.tip_position_m, cold.tip_position_m, atol=2e-8)


def test_tip_force_ramp_on_a_bent_manipulator(model):
    shape = model.solve(3.0)
    for fx in np.arange(1, 21) * -0.01:
        shape = model.solve(3.0, tip_force_n=(fx, 0.0, 0.0), initial=shape)
    cold = model.solve(3.0, tip_force_n=(-0.2, 0.0, 0.0))
    np.testing.assert_allclose(shape.tip_position_m, cold.tip_position_m, atol=2e-8)


JACOBIAN_CASES = [
    ({}, dict(tension_a_n=3.0, tension_b_n=1.0, sliding=(1.0, -1.0))),
    ({}, dict(tension_a_n=2.0, tip_force_n=(0.1, 0.02, -0.1), tip_moment_nm=0.002)),
    ({}, dict(tip_force_n=(0.3, 0.0, 0.0))),
    ({'knot_every': 3, 'first_knot': 2}, dict(tension_a_n=4.0, sliding=-1.0)),
    ({'cables': [1.0]}, dict(tension_a_n=5.0, tip_moment_nm=-0.001)),
    ({'design': 'rectangular', 'pivots_per_joint': 2}, dict(tension_b_n=6.0)),
    ({'friction_coefficient': 0.0, 'sections': 10}, dict(tension_a_n=2.0, tension_b_n=0.5)),
]


@pytest.mark.parametrize('changes, loads', JACOBIAN_CASES)
def test_analytic_jacobian_matches_finite_differences(changes, loads):
    params = load_parameters()
    if 'cables' in changes:
        params = parameters_from_mapping({**DATA['parameters'], **changes})
    else:
        params = params.replace(**changes)
    model = ScanModel(params)
    case = model._loads(loads.get('tension_a_n', 0.0), loads.get('tension_b_n', 0.0),
                        loads.get('tip_force_n', (0.0, 0.0, 0.0)), loads.get('tip_moment_nm', 0.0),
                        loads.get('sliding', 1.0))
    # a bent pose away from equilibrium
    x = model.solve(**loads).solver_state.ev.x
    x = x * (1.0 + 0.2 * np.random.default_rng(7).standard_normal(x.size))
    jac = model._jacobian(model._evaluate(x, case))
    numeric = np.empty_like(jac)
    n = model.n
    for k in range(x.size):
        h = 1e-9 if k < 2 * n else 1e-7           # shifts [m], angles [rad]
        up, down = x.copy(), x.copy()
        up[k] += h
        down[k] -= h
        numeric[:, k] = (model._evaluate(up, case).res - model._evaluate(down, case).res) / (2 * h)
    scale = np.abs(numeric).max(axis=1, keepdims=True)
    assert np.all(np.abs(jac - numeric) <= 1e-6 * scale)


def test_joint_batch_is_joint_equilibrium():
    """The fused beams reproduce the reference joint_equilibrium (loads and Jacobian)."""
    g = joint_geometry(load_parameters())
    n = 7
    rng = np.random.default_rng(3)
    pose = np.column_stack([rng.normal(0, 2e-6, n), rng.normal(0, 2e-5, n),
                            rng.uniform(-0.3, 0.3, n)])
    res, jac, _ = joint_equilibrium(g, pose, np.zeros((n, 3)))
    batch = JointBatch(g, n)
    loads = np.empty(3 * n)
    shift = pose[:, 0] + 1j * pose[:, 1]
    work = batch.evaluate(shift, np.exp(1j * pose[:, 2]), pose[:, 2].copy(), loads)
    got = np.column_stack([loads[0:2 * n:2], loads[1:2 * n:2], loads[2 * n:]])
    assert relative(got, res) <= 1e-12
    assert relative(batch.jacobian(work), jac) <= 1e-10


def test_solve_failure_is_still_a_one_line_error(model):
    with pytest.raises(SolveError, match='did not converge') as info:
        model.solve(1e6, tip_force_n=(0.0, 0.1, 0.0))
    assert '\n' not in str(info.value) and '0.1' in str(info.value)


@pytest.mark.parametrize('loads, bend_rad', [
    # both cables and a compressive tip force: the loaded straight shape is nearly singular,
    # the exact first Newton step points the wrong way (the beams' own Jacobian is used)
    ({'tension_a_n': 2.4938084756594447, 'tension_b_n': 1.8716286743079524,
      'tip_force_n': (0.09720020922997119, -0.16696265987866865, -0.1866919008156302),
      'tip_moment_nm': -0.0004460211453480604, 'sliding': (-1.0, -1.0)}, 1.6255941874362463),
    # Newton cycles across the kink of the friction: proportional loading from straight
    ({'tension_a_n': 4.989893551030308, 'tension_b_n': 0.36340225118191904,
      'tip_force_n': (-0.13610943545560475, -0.05436380091690396, -0.1768162054773199),
      'tip_moment_nm': -0.002126934639126851, 'sliding': (-1.0, 1.0)}, 4.455900981847099),
])
def test_hard_load_cases_converge_to_the_previous_solvers_equilibrium(loads, bend_rad):
    """Found by random load cases; the bend is what the solver before the speed work gave
    (with the parameters shipped then: E = 67 GPa, cable radius 1.33 mm)."""
    model = ScanModel(load_parameters().replace(friction_coefficient=0.3, youngs_modulus_pa=67e9,
                                                cable_radius_m=1.33e-3))
    shape = model.solve(**loads)
    assert shape.residual <= 1.0
    assert abs(shape.bending_angle_rad - bend_rad) <= 2e-6

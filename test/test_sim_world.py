"""Physics of the simulated rig: servo motion, spool, cable tension, friction, tip force."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from sim_fakes import FakeModel

from scan_ros.config import ConfigError
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig
from scan_ros.model import ScanModel, load_parameters


@pytest.fixture(params=['scan', 'fake'])
def model_kind(request):
    """Physics tests run on the paper's model and on the fast explicit stand-in."""
    return request.param


@pytest.fixture
def make_rig(model_kind):
    def make(model=None, **cfg):
        clock = ManualClock()
        cfg.setdefault('cable_slack_m', [0.0, 0.02])  # cable b slack: a alone bends the tip
        if model is None and model_kind == 'scan':
            model = SCAN_MODEL
        rig = SimulatedRig(SimRigConfig(**cfg), model=model or FakeModel(), clock=clock)
        return rig, clock
    return make


SCAN_MODEL = ScanModel(load_parameters())


def pull(rig, clock, goal_rad, servo_id=1, settle_s=1.0):
    rig.set_torque(servo_id, True)
    rig.set_goal_rad(servo_id, goal_rad)
    clock.advance(settle_s)
    return rig.tension_n(rig.cable_of(servo_id))


def test_servo_moves_with_finite_speed_and_only_with_torque(make_rig):
    rig, clock = make_rig(servo_max_speed_rad_s=2.0, servo_position_gain_per_s=50.0)
    rig.set_goal_rad(1, 1.0)
    clock.advance(0.1)
    assert rig.servo_state(1).position_rad == 0.0          # torque off: the shaft stays
    rig.set_torque(1, True)
    assert rig.goal_rad(1) == 0.0                          # enabling holds, like a Dynamixel
    rig.set_goal_rad(1, 1.0)
    clock.advance(0.1)
    state = rig.servo_state(1)
    assert state.position_rad == pytest.approx(0.2, abs=1e-9)  # saturated at 2 rad/s
    assert state.velocity_rad_s == pytest.approx(2.0)
    clock.advance(1.0)
    assert rig.servo_state(1).position_rad == pytest.approx(1.0, abs=1e-6)
    rig.set_torque(1, False)
    rig.set_goal_rad(1, 0.0)
    clock.advance(1.0)
    assert rig.servo_state(1).position_rad == pytest.approx(1.0, abs=1e-6)


def test_spool_turns_angle_into_cable_displacement(make_rig):
    rig, clock = make_rig(spool_radius_m=0.008, cable_slack_m=[0.001, 0.02])
    pull(rig, clock, 0.5)
    assert rig.displacements_m()[0] == pytest.approx(0.5 * 0.008 - 0.001, abs=1e-9)


def test_tension_rises_monotonically_with_pull_and_bends_further(make_rig):
    rig, clock = make_rig(cable_slack_m=[0.0005, 0.02])
    tensions, bends = [], []
    for goal in np.linspace(0.0, 0.4, 21):
        tensions.append(pull(rig, clock, goal))
        bends.append(rig.shape().bending_angle_rad)
    tensions, bends = np.array(tensions), np.array(bends)
    taut = tensions > 0
    assert taut.sum() >= 15
    assert np.all(np.diff(tensions[taut]) > 0)
    assert np.all(np.diff(bends[taut]) > 0)
    assert bends[-1] > np.radians(20)


def test_slack_cable_reads_zero_and_release_returns_to_zero(make_rig):
    rig, clock = make_rig(cable_slack_m=[0.002, 0.02], tension_noise_n=0.0)
    assert pull(rig, clock, 0.15) == 0.0                   # 1.5 mm of 2 mm slack taken up
    assert rig.measured_tension_n('cable_a') == 0.0
    assert rig.shape().bending_angle_rad == pytest.approx(0.0, abs=1e-12)
    assert pull(rig, clock, 0.5) > 1.0
    assert pull(rig, clock, 0.0) == 0.0
    assert rig.shape().bending_angle_rad == pytest.approx(0.0, abs=1e-6)  # solver tolerance


def test_noise_and_offset_on_the_measured_tension_only(make_rig):
    rig, clock = make_rig(tension_noise_n=0.01, tension_offset_n=[0.2, 0.0])
    pull(rig, clock, 0.3)
    true = rig.tension_n('cable_a')
    samples = np.array([rig.measured_tension_n('cable_a') for _ in range(400)])
    assert rig.tension_n('cable_a') == true
    assert samples.mean() == pytest.approx(true + 0.2, abs=0.003)
    assert samples.std() == pytest.approx(0.01, rel=0.2)


def test_friction_gives_hysteresis_without_a_jump_at_reversal(make_rig):
    rig, clock = make_rig()
    up = pull(rig, clock, 0.3)
    k = rig.config.cable_stiffness_n_per_m
    step = 0.0005  # rad -> 5 um of cable
    previous = up
    for i in range(1, 41):  # release slowly: stick (cable stretch only), then slide
        tension = pull(rig, clock, 0.3 - i * step, settle_s=0.05)
        assert previous - tension <= k * step * 0.01 + 1e-9  # never faster than the stretch
        assert tension < previous
        previous = tension
    down = previous
    pull(rig, clock, 0.3 - 40 * step - 0.05)  # go lower, then pull back to the same angle
    back_up = pull(rig, clock, 0.3 - 40 * step)
    assert back_up > down            # the pulling branch lies above the releasing one
    assert rig.solver_status.sliding == 1


def test_antagonistic_cables_bend_opposite_ways(make_rig):
    rig, clock = make_rig(cable_slack_m=[0.0, 0.0])
    ta = pull(rig, clock, 0.2, servo_id=1)
    tip_a = rig.shape().tip_position_m
    assert tip_a[0] > 0
    assert rig.tension_n('cable_b') > 0      # b held taut: bending toward +x stretches it
    pull(rig, clock, -0.4, servo_id=2)       # give b slack: a's tension drops, more bend
    assert rig.tension_n('cable_b') == 0.0
    assert rig.tension_n('cable_a') < ta
    pull(rig, clock, -0.4, servo_id=1)
    tb = pull(rig, clock, 0.2, servo_id=2)
    assert tb > 0 and rig.tension_n('cable_a') == 0.0
    assert rig.shape().tip_position_m[0] < 0


def test_tip_force_deflects_the_tip_and_loads_the_cables(make_rig):
    rig, clock = make_rig(cable_slack_m=[0.02, 0.02])  # both cables slack: the stage alone
    rig.set_tip_force((0.05, 0.0, 0.0))
    clock.advance(0.01)
    assert rig.shape().tip_position_m[0] > 1e-4
    assert rig.tension_n('cable_a') == 0.0 and rig.tension_n('cable_b') == 0.0
    assert np.allclose(rig.tip_force_n, [0.05, 0.0, 0.0])
    rig.set_tip_force((0.0, 0.0, 0.0))
    assert rig.shape().tip_position_m[0] == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError):
        rig.set_tip_force((np.nan, 0.0, 0.0))

    rig, clock = make_rig(cable_slack_m=[0.0, 0.0])    # both taut: the stage loads them
    rig.set_tip_force((0.05, 0.0, 0.0))
    clock.advance(0.01)
    # bending toward +x shortens a's path (slack) and lengthens b's (stretched)
    assert rig.tension_n('cable_a') == 0.0
    assert rig.tension_n('cable_b') > 0.0
    assert rig.shape().tip_position_m[0] > 0.0


def test_a_failing_model_holds_the_shape_and_reports(make_rig):
    rig, clock = make_rig(model=FakeModel(fail_above_n=2.0))
    below = pull(rig, clock, 0.2)
    assert below < 2.0
    bend = rig.shape().bending_angle_rad
    t1 = pull(rig, clock, 0.3)
    status = rig.solver_status
    assert status.held and 'above 2.0 N' in status.last_error
    assert rig.shape().bending_angle_rad == bend     # last good shape kept
    t2 = pull(rig, clock, 0.35)
    assert t2 > t1 > below                           # the stretch still reads more pull
    # a model that keeps failing is retried after a back-off, not on every call
    solves = rig.solver_status.model_solves
    for i in range(60):
        pull(rig, clock, 0.35 + 0.001 * i, settle_s=0.01)
    assert rig.solver_status.held
    assert rig.solver_status.model_solves - solves < 60
    for _ in range(20):  # back below the failing range: it recovers within the back-off
        tension = pull(rig, clock, 0.1, settle_s=0.01)
        if not rig.solver_status.held:
            break
    status = rig.solver_status
    assert not status.held and status.last_error == '' and status.converged
    assert tension < 2.0


def test_unchanged_inputs_are_not_resolved(make_rig):
    rig, clock = make_rig()
    pull(rig, clock, 0.3)
    solves = rig.solver_status.model_solves
    for _ in range(50):
        clock.advance(0.005)
        rig.tension_n('cable_a')
        rig.shape()
    assert rig.solver_status.model_solves == solves


def test_servo_plant_and_tension_source_interfaces(make_rig):
    rig, clock = make_rig()
    state = rig.update(1, 0.3, True, now_s=0.0)
    assert state.position_rad == 0.0
    state = rig.update(1, 0.3, True, now_s=1.0)
    assert state.position_rad == pytest.approx(0.3, abs=1e-6)
    assert state.load_fraction > 0
    assert rig.tension_n('cable_a', 1.0) > 0
    state = rig.update(1, 0.0, False, now_s=2.0)    # torque off: goal ignored, shaft stays
    assert rig.update(1, 0.0, False, now_s=3.0).position_rad == pytest.approx(0.3, abs=1e-6)
    with pytest.raises(KeyError, match='no servo 7'):
        rig.update(7, 0.0, True, now_s=3.0)
    with pytest.raises(KeyError, match='no cable'):
        rig.tension_n('cable_c')


def test_true_parameters_may_differ_from_the_nominal_ones():
    nominal = load_parameters()
    soft = SimulatedRig(SimRigConfig(youngs_modulus_pa=0.8 * nominal.youngs_modulus_pa,
                                     friction_coefficient=0.0, cable_slack_m=[0.0, 0.02]),
                        clock=ManualClock())
    assert soft.model.params.youngs_modulus_pa == pytest.approx(0.8 * nominal.youngs_modulus_pa)
    assert soft.model.params.friction_coefficient == 0.0
    stock = SimulatedRig(SimRigConfig(cable_slack_m=[0.0, 0.02]), clock=ManualClock())
    assert stock.model.params.youngs_modulus_pa == nominal.youngs_modulus_pa
    bends = []
    for rig in (stock, soft):
        rig.set_torque(1, True)
        rig.set_goal_rad(1, 0.25)
        rig.clock.advance(1.0)
        bends.append((rig.tension_n('cable_a'), rig.shape().bending_angle_rad))
    # the softer, frictionless truth bends further per newton
    assert bends[1][1] / bends[1][0] > 1.2 * bends[0][1] / bends[0][0]


def test_bad_configuration_is_one_line_error():
    with pytest.raises(ConfigError, match='servo_ids'):
        SimulatedRig(SimRigConfig(servo_ids=[1]), model=FakeModel())
    with pytest.raises(ConfigError, match='slack'):
        SimulatedRig(SimRigConfig(cable_slack_m=[-0.001, 0.0]), model=FakeModel())


def test_world_is_thread_safe_on_the_real_clock():
    rig = SimulatedRig(SimRigConfig(cable_slack_m=[0.0, 0.02]), model=FakeModel())
    rig.set_torque(1, True)
    errors = []

    def servo():
        try:
            for i in range(300):
                rig.set_goal_rad(1, 0.3 * (i % 50) / 50)
                rig.servo_state(1)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    def sensor():
        try:
            for _ in range(300):
                assert rig.tension_n('cable_a') >= 0.0
                rig.shape()
        except Exception as exc:  # pragma: no cover
            errors.append(exc)

    threads = [threading.Thread(target=f) for f in (servo, sensor, sensor)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors

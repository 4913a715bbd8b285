"""The shape controller on the simulated rig, without ROS (scan_ros.hardware.sim.shape_loop).

The rig's manipulator differs from the controller's model as the issue asks (E -10 %,
friction x1.5); the servo loop, its tension controller and the load cells are the nodes'
own code on the rig's manual clock, the camera a stand-in that delivers the true tip late.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scan_ros.control.shape_controller import (
    CLOSED_LOOP,
    FEEDFORWARD,
    HOLDING,
    TAKE_UP_FADE_RAD,
    ShapeController,
    ShapeControllerConfig,
    antagonist_take_up_n,
)
from scan_ros.control.shape_estimator import ShapeEstimator
from scan_ros.control.shape_map import LOADING, ShapeMap
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.shape_loop import ShapeLoop
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig
from scan_ros.model import ScanModel, load_parameters
from scan_ros.model.inverse import UnreachableGoalError

NOMINAL = load_parameters()
TRUE_E = NOMINAL.youngs_modulus_pa * 0.9
TRUE_MU = NOMINAL.friction_coefficient * 1.5
DEG = math.pi / 180


@pytest.fixture(scope='module')
def nominal_map():
    return ShapeMap(ScanModel(NOMINAL), 9.0, 0.0, step_n=0.1)


def make_loop(shape_map, estimate=False, true_e=TRUE_E, true_mu=TRUE_MU, camera=True,
              tension_latency_s=0.0, **config):
    clock = ManualClock()
    rig = SimulatedRig(SimRigConfig(youngs_modulus_pa=true_e, friction_coefficient=true_mu),
                       clock=clock)
    controller = ShapeController(shape_map, ShapeControllerConfig(**config))
    estimator = ShapeEstimator(NOMINAL) if estimate else None
    loop = ShapeLoop(rig, clock, controller, estimator, control_hz=25.0, camera_fps=20.0,
                     camera_latency_s=0.1, tension_latency_s=tension_latency_s)
    loop.camera_on = camera
    loop.run(0.3)              # the camera's first frames are in before the first goal
    return loop


def true_angle(loop) -> float:
    return loop.rig.shape().bending_angle_rad


def test_feedforward_only_without_a_tracked_tip_says_so(nominal_map):
    loop = make_loop(nominal_map, camera=False)
    loop.goal_angle(60 * DEG)
    loop.run(3.0)
    c = loop.controller
    assert c.mode == FEEDFORWARD and 'no tracked tip' in c.message
    assert c.settled                                    # the tensions reached the setpoints
    # the model alone is off on this rig (the reason for the feedback)
    assert abs(true_angle(loop) - 60 * DEG) > 1.5 * DEG
    assert c.status()['feedback'] is True
    # nothing would pull the rest in: the feedforward aims at the goal itself, not short
    assert c.ref.target == pytest.approx(60 * DEG)


def test_feedback_switched_off_aims_the_feedforward_at_the_goal(nominal_map):
    loop = make_loop(nominal_map)
    c = loop.controller
    loop.goal_angle(45 * DEG)
    assert c.ref.target < 45 * DEG * 0.95           # closed loop: approached short
    c.set_feedback(False)
    loop.goal_angle(90 * DEG)
    assert c.ref.target == pytest.approx(90 * DEG)
    loop.run(4.0)
    assert c.mode == FEEDFORWARD and 'switched off' in c.message and c.settled


def test_closed_loop_reaches_the_goal_the_model_alone_misses(nominal_map):
    loop = make_loop(nominal_map)
    for goal in (30, 60):
        loop.goal_angle(goal * DEG)
        loop.run(4.0)
    c = loop.controller
    assert c.mode == CLOSED_LOOP and c.settled, c.message
    # the model's own measurement error (a wrong friction bends the tip curve) remains:
    # well under a degree, where the model alone misses by 5
    assert abs(true_angle(loop) - 60 * DEG) < 0.6 * DEG
    assert c.model_error[LOADING] > 0.03               # it measured that the rig bends more
    status = c.status()
    assert status['goal_rad'] == pytest.approx(60 * DEG) and status['settled']
    assert status['mode'] == CLOSED_LOOP


def test_the_hold_pulls_a_goal_reached_short_in(nominal_map):
    """Approached well short, the still tip is pulled in by the hold's integral action."""
    loop = make_loop(nominal_map, first_approach_margin=0.2, approach_margin=0.2)
    c = loop.controller
    loop.goal_angle(45 * DEG)
    assert c.ref.target == pytest.approx(36 * DEG)      # the ramp alone ends 20 % short
    added = []
    loop.run(6.0, lambda _t: added.append(c.integral_rad))
    assert max(added) > 3 * DEG                         # what the hold added
    assert c.settled and abs(c.measured_rad - 45 * DEG) <= 0.2 * DEG


def test_anti_windup_at_the_tension_limit_and_no_setpoint_at_or_above_it(nominal_map):
    """On a much stiffer manipulator a goal the model can reach needs more than the
    limit: the command stops there, saturated, without winding up."""
    loop = make_loop(nominal_map, true_e=NOMINAL.youngs_modulus_pa * 1.8)
    c = loop.controller
    high = nominal_map.reachable_rad(LOADING)[1]
    loop.goal_angle(high - 5 * DEG)
    loop.run(5.0)
    assert c.saturated == 'tension_limit' and 'saturated' in c.message
    top = np.nanmax(loop.trace.setpoint_a_n)
    assert top < c.config.max_tension_n
    loop.goal_angle(60 * DEG)                           # back to a reachable goal at once
    loop.run(6.0)
    assert not c.saturated and c.settled
    assert abs(c.measured_rad - 60 * DEG) < 0.3 * DEG


def test_a_goal_change_is_a_ramp_limited_in_rate(nominal_map):
    loop = make_loop(nominal_map, angle_rate_rad_s=1.0)
    loop.goal_angle(90 * DEG)
    loop.run(2.5)
    t = np.asarray(loop.trace.t_s)
    ref = np.asarray(loop.trace.reference_rad)
    rates = np.abs(np.diff(ref)) / np.diff(t)
    assert rates.max() <= 1.0 + 1e-6
    c = loop.controller
    assert ref[-1] == pytest.approx(c.ref.target)
    # the ramp ends short of the goal by the first approach's margin; the hold pulls on
    assert c.ref.target == pytest.approx(90 * DEG * (1 - c.config.first_approach_margin))


def test_an_inward_step_dips_past_the_goal_and_ends_pulling(nominal_map):
    loop = make_loop(nominal_map)
    loop.goal_angle(90 * DEG)
    loop.run(4.0)
    start = len(loop.trace.t_s)
    loop.goal_angle(60 * DEG)
    loop.run(5.0)
    c = loop.controller
    ref = np.asarray(loop.trace.reference_rad[start:])
    assert ref.min() <= 60 * DEG - 0.5 * c.config.undershoot_rad       # the dip
    assert ref[-1] == pytest.approx(c.ref.target) and c.ref.target <= 60 * DEG
    # from the bottom of the dip on, the agonist is only pulled
    setpoints = np.asarray(loop.trace.setpoint_a_n[start:])
    bottom = int(np.argmin(ref))
    up = setpoints[bottom + 5:]                       # once it turned (the branch deadband)
    hold = c.config.hold_release_n
    assert np.all(np.diff(up) >= -hold - 1e-9)       # up, or the hold's one small release
    assert c.branch == LOADING and c.settled
    assert abs(true_angle(loop) - 60 * DEG) < 0.6 * DEG


def test_a_camera_lost_during_a_move_holds_the_last_setpoints(nominal_map):
    loop = make_loop(nominal_map)
    loop.goal_angle(30 * DEG)
    loop.run(3.0)
    loop.goal_angle(90 * DEG)
    loop.run(0.4)
    loop.camera_on = False
    loop.run(0.8)                                     # the tip times out after 0.5 s
    c = loop.controller
    start = len(loop.trace.t_s)
    loop.run(1.0)
    assert c.mode == HOLDING and 'camera lost' in c.message
    held = np.asarray(loop.trace.setpoint_a_n[start:])
    assert np.ptp(held) == 0.0
    reference = c.reference_rad
    assert reference < 90 * DEG                       # the move waits
    loop.camera_on = True
    loop.run(6.0)
    assert c.mode == CLOSED_LOOP and c.settled
    assert abs(c.measured_rad - 90 * DEG) < 0.3 * DEG


def test_goals_outside_the_reachable_set_are_refused_and_the_goal_kept(nominal_map):
    loop = make_loop(nominal_map)
    c = loop.controller
    loop.goal_angle(30 * DEG)
    with pytest.raises(UnreachableGoalError) as info:
        c.set_goal_angle(300 * DEG, loop.clock())
    c.refuse(info.value)
    assert info.value.reason == 'tension_limit'
    assert c.goal.angle_rad == pytest.approx(30 * DEG)           # not clipped, not replaced
    status = c.status()
    assert status['refused_reason'] == 'tension_limit' and 'tension limit' in status['refused']
    with pytest.raises(ValueError):
        c.set_goal_angle(math.nan, loop.clock())
    loop.run(4.0)
    assert c.settled and c.goal.angle_rad == pytest.approx(30 * DEG)


def test_a_tip_goal_is_reached_at_its_projection(nominal_map):
    loop = make_loop(nominal_map)
    c = loop.controller
    target = nominal_map.tip_for_angle(50 * DEG, LOADING) + np.array([3e-4, 0.0])
    goal = c.set_goal_tip((target[0], 0.0, target[1]), loop.clock())
    assert 0 < goal.projection_distance_m < 3e-4 + 1e-9
    assert goal.angle_rad == pytest.approx(50 * DEG, abs=2 * DEG)
    loop.run(6.0)
    assert c.settled and np.linalg.norm(
        np.asarray(c.status()['goal_tip_m']) - nominal_map.tip_for_angle(goal.angle_rad,
                                                                         LOADING)) < 1e-9


def test_a_stream_of_goals_is_tracked(nominal_map):
    loop = make_loop(nominal_map)
    c = loop.controller
    loop.goal_angle(-40 * DEG)
    loop.run(3.0)
    t0 = loop.clock()
    errors = []

    def stream(now: float) -> None:
        phase = now - t0
        goal = -40 * DEG * math.cos(2 * math.pi * 0.2 * phase)
        c.set_goal_angle(goal, now)
        if phase > 0.5:
            errors.append(true_angle(loop) - goal)

    loop.run(2.5, stream)
    assert c.ref.stream
    assert math.degrees(math.sqrt(np.mean(np.square(errors)))) < 2.0


def test_a_stream_delivered_in_bunches_keeps_its_rate():
    """Goals of a 0.3 rad/s ramp made at 20 Hz but delivered in bunches (a busy PC: two or
    three a fraction of a millisecond apart every 0.15 s): the measured rate stays the
    stream's, so the extrapolation and the lead do not jump."""
    from scan_ros.control.shape_reference import Reference
    cfg = ShapeControllerConfig()
    ref = Reference(cfg)
    ref.step(0.5, 0.0)
    rates, leads = [], []
    for burst in range(40):
        arrival = 1.0 + 0.15 * burst
        for i in range(3):
            made = 1.0 + 0.05 * (3 * burst + i)
            ref.follow(0.5 + 0.3 * (made - 1.0), arrival + 2e-4 * i)
            ref.advance(arrival + 2e-4 * i, 2e-4)
            rates.append(ref.rate)
            leads.append(ref.lead)
    assert ref.stream
    assert max(abs(r) for r in rates[3:]) < 2 * 0.3       # unfiltered: ~1000 rad/s
    assert max(abs(v) for v in leads[3:]) < 2 * 0.3 * (cfg.lead_s + 0.15)


def test_a_bunched_stream_is_followed_as_a_regular_one(nominal_map):
    """The tip_targets sinusoid on a busy PC: from rest at -90 deg, goals -90 cos(2 pi
    0.05 t) made at 20 Hz arrive in bunches every 0.12 s (fractions of a millisecond
    apart). The bending follows them as it follows the same goals delivered on time; a
    rate measured over the bunch's sub-millisecond gaps threw the command tens of
    degrees off."""
    def goal_at(t: float) -> float:
        return -90 * DEG * math.cos(2 * math.pi * 0.05 * t)

    def run(bunch: int) -> list[float]:
        loop = make_loop(nominal_map)
        c = loop.controller
        loop.goal_angle(-90 * DEG)
        loop.run(8.0)
        t0, made, cycles, angles = loop.clock(), [0.0], [0], []

        def deliver(now: float) -> None:
            cycles[0] += 1
            if cycles[0] % bunch == 0:
                i = 0
                while made[0] <= now - t0:
                    c.set_goal_angle(goal_at(made[0]), now + 1e-4 * i)
                    made[0] += 0.05
                    i += 1
            angles.append(true_angle(loop))

        loop.run(4.0, deliver)
        assert c.ref.stream
        return angles

    regular, bunched = run(1), run(3)
    n = min(len(regular), len(bunched))
    assert math.degrees(np.max(np.abs(np.subtract(regular[:n], bunched[:n])))) < 3.0


def test_a_stream_toward_straight_takes_up_the_antagonist_before_it_crosses(nominal_map):
    """Unbending from -90 deg leaves cable a slack; within take_up_rad of straight it is
    held taut, so by the time the reference crosses straight it already pulls."""
    loop = make_loop(nominal_map)
    c = loop.controller
    loop.goal_angle(-90 * DEG)
    loop.run(8.0)
    t0 = loop.clock()
    at_crossing: list[float] = []

    def stream(now: float) -> None:
        c.set_goal_angle(-90 * DEG * math.cos(2 * math.pi * 0.05 * (now - t0)), now)
        if not at_crossing and c.ref.angle >= 0.0:
            at_crossing.append(loop.rig.tensions_n()['cable_a'])

    loop.run(6.0, stream)
    assert at_crossing and at_crossing[0] > 0.5 * c.config.take_up_n


def test_the_antagonist_of_a_stream_is_kept_taut_while_it_unbends_and_near_straight():
    n, rad, fade = 0.2, 0.6, TAKE_UP_FADE_RAD
    assert antagonist_take_up_n(False, 0.1, 0.0, n, rad) == 0.0      # steps: never
    assert antagonist_take_up_n(True, 0.3, 0.0, n, rad) == n         # near straight
    assert antagonist_take_up_n(True, -0.6, 0.0, n, rad) == n
    # bending away beyond take_up_rad: let go over TAKE_UP_FADE_RAD (a ramp, no step)
    assert antagonist_take_up_n(True, -(rad + 0.5 * fade), 0.0, n, rad) == \
        pytest.approx(0.5 * n)
    assert antagonist_take_up_n(True, 1.3, 0.0, n, rad) == 0.0
    # unbending from 90 deg: taken up over TAKE_UP_FADE_RAD from the turn, then held
    assert antagonist_take_up_n(True, 1.5, 0.5 * fade, n, rad) == pytest.approx(0.5 * n)
    assert antagonist_take_up_n(True, -1.2, 0.3, n, rad) == n


def test_the_first_goal_of_a_stream_from_rest_does_not_dip():
    """A trajectory from rest toward straight begins with a change smaller than a step:
    it begins a stream (the reference follows it), not a step that would dip
    undershoot_rad past it, a release the tensions then hold for a second."""
    from scan_ros.control.shape_reference import Reference
    ref = Reference(ShapeControllerConfig())
    ref.step(-90 * DEG, 0.0, -89.1 * DEG)
    t = 0.0
    while t < 5.0:
        t += 0.04
        ref.advance(t, 0.04)
    assert ref.at_rest
    goal = -89.09 * DEG                     # a little toward straight, 5 s after the last
    assert ref.is_stream(goal)
    ref.follow(goal, t + 0.04)
    ref.advance(t + 0.04, 0.04)
    assert not ref.waypoints and abs(ref.angle + ref.lead - goal) < 0.1 * DEG


def test_a_sinusoid_crosses_straight_with_late_tension_readings(nominal_map):
    """Tension readings delivered 50 ms late (a busy PC): servo_node's overshoot bound then
    lets a cable lead the position of its newest reading less, so the tensions lag a
    moving setpoint further and a slack antagonist is reeled in slowly. The controller
    measures that lag and leads the stream by it (with fresh readings it stays near
    lead_s), and keeps the antagonist taut while the stream unbends: taut, not slack, when
    it crosses straight."""
    leads = []
    for latency in (0.0, 0.05):
        loop = make_loop(nominal_map, tension_latency_s=latency)
        c = loop.controller
        loop.goal_angle(-90 * DEG)
        loop.run(8.0)
        t0 = loop.clock()
        at_crossing: list[float] = []

        def stream(now: float, c=c, t0=t0, loop=loop, at_crossing=at_crossing) -> None:
            goal = -90 * DEG * math.cos(2 * math.pi * 0.05 * (now - t0))
            c.set_goal_angle(goal, now)
            if not at_crossing and goal >= 0.0:
                at_crossing.append(loop.rig.tensions_n()['cable_a'])

        loop.run(5.5, stream)
        assert c.ref.stream and c.ref.stream_lead_s == pytest.approx(
            max(c.config.lead_s, c.tension_lag.lag_s))
        leads.append(c.ref.stream_lead_s)
        assert at_crossing[0] > 0.5 * c.config.take_up_n   # (without: slack, 0 N)
    assert leads[0] < c.config.lead_s + 0.03
    assert leads[1] > leads[0] + 0.02

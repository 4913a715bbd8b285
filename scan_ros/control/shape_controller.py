"""Closed-loop bending control: tension setpoints for a bending-angle or tip goal (no ROS).

shape_controller_node calls :meth:`ShapeController.update` every cycle with the newest
tracked tip and tensions, and sends the returned tension setpoints to servo_node, whose
tension controller moves the servos (its tension ceiling still guards every cable).

Why tension setpoints, not cable positions. The static model maps tensions to shapes, so
its inverse gives tensions directly; a cable position would add what the model does not
know (the cable's stretch, ~0.33 mm per newton on the bench, slack, creep on the spool).
Near 90 deg a newton is ~8 mm at the tip: the load cells' 5 mN noise is ~0.04 mm, which
the tension loop averages, while one servo encoder count (15 um of cable on the 10 mm
spool, ~17 mN) is ~0.14 mm whichever interface commands it. And with tensions the limit is
part of the command: no setpoint is ever at or above ``max_tension_n``.

How a goal is reached (the reference: :mod:`scan_ros.control.shape_reference`):

* **Feedforward.** A :class:`~scan_ros.control.shape_map.ShapeMap` of the model gives the
  agonist tension for the command angle on the friction branch the motion is on (loading
  while the agonist is pulled, unloading while released: at 90 deg 3.3 vs 2.7 N), divided
  by the model error the observer measured, ``lead_s`` ahead of a moving reference.
* **Observer.** The tracked angle over the model's angle at the tension that holds the
  shape is the model's error: taken at each rest on the loading branch (the still tip and
  the highest tension since the knots last slid back: no timing involved) for the goals
  to come, and, while streaming, continuously from tips and the tensions measured when they
  were captured (low-pass filtered, ``observer_time_s``, per branch). The tensions only
  move the way of the branch (a correction that turned them back mid-move would make the
  knots stick).
* **One-sided approach and hold.** The last motion into a goal pulls the agonist, so the
  knots slide all the way in; a step toward straight dips past the goal first and waits
  there until the tip shows the knots slid back. At rest the tip is judged once it is
  still (``still_window_s``, captured after the motion and after the tensions arrived;
  whatever the camera's and the bus's latency): short of the goal, the error is added to
  the command (the hold's integral action, ``nudge_gain``, never further into a limit);
  past it by more than ``overshoot_tolerance_rad``, the goal is approached again, aiming
  lower (a small release would only make the knots stick); in between the goal is reached
  and the agonist is held ``hold_release_n`` below the tension that reached it, where the
  tension loop's dither only releases, which the sticking knots do not follow.
* **Streams** (trajectories) are tracked with a band-limited integral of the error
  (``integral_gain_per_s``) and the friction reversed ahead of each turning point. The
  feedforward leads a stream by the tension loop's lag as measured (setpoints sent against
  the tensions read: :mod:`scan_ros.control.tension_lag`; ``lead_s`` at least,
  ``max_lead_s`` at most): late readings make servo_node's overshoot bound hold the
  tension back further behind a ramp, 0.2 s on a busy PC. Its antagonist is kept taut
  while it unbends and near straight (:func:`antagonist_take_up_n`).
* **Model estimate.** At each rest on the loading branch the pair (tension holding the
  shape, tracked tip) goes to the estimator (:mod:`scan_ros.control.shape_estimator`),
  whose refit comes back as a new map, taken at the next step goal. Feedforward only with
  a tracked tip, the pairs are taken all the same, but the map waits until the feedback is
  switched on (the feedforward stays the nominal model's).
* **Without a tracked tip** (none since the goal arrived, or feedback switched off) the
  goal is tracked by the feedforward alone and the status says so. A camera lost during a
  move holds the last setpoints until the tip is back (or a new goal comes, which is then
  tracked by the feedforward alone).

Safety (:mod:`scan_ros.control.shape_safety`, checked on every output): a setpoint is never
at or above ``max_tension_n``, the model's predicted peak strain never above its limit, and
a goal beyond the reachable set is refused with the reason (the previous goal stays).
Angles are rad about +y (positive bends toward +x, cable a), tips (x, z) in scan_base [m].
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from scan_ros import names
from scan_ros.config import ConfigError, setting
from scan_ros.control import shape_safety
from scan_ros.control.shape_estimator import PairSample
from scan_ros.control.shape_map import LOADING, UNLOADING, ShapeMap
from scan_ros.control.shape_reference import Reference
from scan_ros.control.tension_lag import TensionLag
from scan_ros.model.inverse import UnreachableGoalError

CABLE_A, CABLE_B = names.CABLE_NAMES

# modes reported in the status
IDLE, CLOSED_LOOP, FEEDFORWARD, HOLDING, FAULT = \
    'idle', 'closed_loop', 'feedforward', 'holding', 'fault'
BRANCH_NAMES = {LOADING: 'loading', UNLOADING: 'unloading'}


@dataclass
class ShapeControllerConfig:
    """Gains, limits and timing of the shape controller (shape_controller_node parameters)."""

    max_tension_n: float = setting(
        9.0, 'setpoints stay below this; the reachable set ends here (keep it below '
        "servo_node's tension_limit_n) [N]", low=0.1, high=50.0, read_only=True)
    pretension_n: float = setting(
        0.0, "the antagonist's tension (0: slack, as in the model's free bending; a taut "
        'antagonist keeps a stream through straight from stalling on slack, but its '
        'tension loop then has to arrive too before a rest is judged: slower steps) [N]',
        low=0.0, high=5.0, read_only=True)
    take_up_n: float = setting(
        0.2, 'while a stream unbends, or is within take_up_rad of straight, the antagonist is '
        'held at least this taut (reeled in as its path shortens), so it is not slack when '
        'it takes over: servo_node pulls a slack cable in by at most (setpoint + '
        'max_overshoot_n) / stiffness per tension reading, slowly when the readings are '
        'late [N]', low=0.0, high=1.0)
    take_up_rad: float = setting(
        0.6, 'see take_up_n; bending away beyond it, the take-up is let go over 0.1 rad '
        '[rad]', low=0.0, high=1.0)
    max_antagonist_excess_n: float = setting(
        0.3, "the agonist's setpoint follows the antagonist's measured tension off its own "
        'setpoint, up to this either way (0: off) [N]', low=0.0, high=2.0)
    angle_rate_rad_s: float = setting(
        1.0, 'fastest reference motion toward a step goal [rad/s]', low=0.01, high=50.0)
    lead_s: float = setting(
        0.08, "the feedforward runs this far ahead of a moving reference (the tension loop's "
        'lag) [s]', low=0.0, high=1.0)
    max_lead_s: float = setting(
        0.4, "a stream is led by the tension loop's measured lag (setpoints sent against the "
        'tensions measured) when that is longer than lead_s, up to this (at most lead_s: '
        'always lead_s) [s]', low=0.0, high=1.0)
    integral_gain_per_s: float = setting(
        2.0, 'streaming: rate at which the bending-angle error is integrated into the '
        'command [1/s]', low=0.0, high=100.0)
    integral_band_rad: float = setting(
        0.02, 'while streaming, only errors within this are integrated (larger ones are '
        'transients: the lag at a start, a slip at a turning point) [rad]',
        low=1e-4, high=1.0)
    integrate_band_n: float = setting(
        0.015, 'at rest, the tip is judged only once the tensions are this close to their '
        'setpoints (the tension loop has arrived) [N]', low=1e-4, high=1.0)
    observer_time_s: float = setting(
        0.2, "time constant of the model-error estimate (tracked angle / the model's angle "
        'at the measured tensions) [s]', low=0.0, high=30.0)
    observer_min_rad: float = setting(
        0.05, 'the model error is estimated only beyond this bending angle [rad]',
        low=0.0, high=1.0)
    max_model_error: float = setting(
        0.5, 'a larger relative model error is taken for a bad measurement [-]',
        low=0.01, high=10.0)
    response_s: float = setting(
        0.1, 'a tracked tip counts for a rest (or after a correction) only if captured this '
        'long after the motion stopped [s]', low=0.0, high=5.0)
    still_window_s: float = setting(
        0.2, 'at rest, the tracked angle must stay within still_tolerance_rad over this '
        'much capture time before it is judged [s]', low=0.0, high=5.0)
    still_tolerance_rad: float = setting(
        1e-3, 'see still_window_s [rad]', low=1e-6, high=0.1)
    approach_margin: float = setting(
        0.01, 'a step goal is approached this much short (relative), the rest pulled at rest '
        '[-]', low=0.0, high=0.5)
    first_approach_margin: float = setting(
        0.12, '... and this much until a rest has shown the model error (a wrong E or friction '
        'can bend the manipulator 10 % further than the model says) [-]', low=0.0, high=0.5)
    nudge_full_rad: float = setting(
        0.01, 'at rest, short of the goal by up to this: the whole error is added to the '
        'command (the integral action of a hold, one step per still tip) [rad]',
        low=0.0, high=0.5)
    nudge_gain: float = setting(
        0.8, '... short by more: this fraction of it (at least nudge_full_rad; a large '
        'error may be partly creep still to come, and a goal overshot costs a renewed '
        'approach) [-]', low=0.0, high=2.0)
    pair_peak_n: float = setting(
        0.03, "a rest whose raw agonist tension peaked this far above the smoothed peak gives "
        'the estimator no pair (the spike, not the tension held, may have made the shape) '
        '[N]', low=0.0, high=1.0)
    stuck_margin_m: float = setting(
        2e-5, "a tracked tip this much nearer the other friction branch's curve counts as "
        'held by sticking knots [m]', low=0.0, high=0.01)
    step_threshold_rad: float = setting(
        0.05, 'a goal change at least this large is a step (a ramp with a one-sided '
        'approach); smaller ones in quick succession are a stream [rad]', low=1e-4, high=1.0)
    stream_rate_window_s: float = setting(
        0.1, "a stream's rate is measured over goals at least this far apart in arrival time "
        '(a busy PC delivers goals bunched: two a millisecond apart would give a rate many '
        "times the stream's) [s]", low=0.0, high=2.0)
    stream_timeout_s: float = setting(
        0.5, 'a goal this long after the previous one starts afresh (no stream) [s]',
        low=0.01, high=10.0)
    undershoot_rad: float = setting(
        0.1, 'a goal reached by releasing is first passed by this much, then approached by '
        'pulling [rad]', low=0.0, high=0.5)
    reapproach_after_s: float = setting(
        0.25, 'a goal reached by releasing and held this long is approached again by pulling '
        '[s]', low=0.0, high=10.0)
    dip_timeout_s: float = setting(
        1.5, 'longest wait at the dip of a one-sided approach before it is deepened (or, '
        'without a tracked tip, left) [s]', low=0.01, high=20.0)
    approach_band_rad: float = setting(
        0.1, 'the last part of a step, taken at approach_rate_rad_s [rad]', low=0.0, high=1.0)
    approach_rate_rad_s: float = setting(
        0.25, 'reference rate over the last approach_band_rad of a step [rad/s]',
        low=0.01, high=50.0)
    hold_release_n: float = setting(
        0.01, 'a settled goal is held this much below the tension that reached it, at most '
        '[N]', low=0.0, high=1.0)
    hold_release_fraction: float = setting(
        0.3, '... and at most this fraction of the friction band at the goal', low=0.0,
        high=1.0)
    overshoot_tolerance_rad: float = setting(
        0.004, 'a held goal overshot by more than this is approached again [rad]',
        low=1e-5, high=0.5)
    first_overshoot_fraction: float = setting(
        0.01, '... until the model is an estimate: this fraction of the goal [-]',
        low=0.0, high=0.2)
    max_reapproaches: int = setting(3, 'renewed approaches of one goal (and deepenings of a '
                                    'dip) at most', low=0, high=100)
    branch_deadband_rad: float = setting(
        0.005, 'motion against the present friction direction that reverses it [rad]',
        low=0.0, high=0.2)
    reversal_lead_s: float = setting(
        0.25, 'a streamed goal reverses the friction direction this long before its turning '
        'point (the time the tension takes across the friction band) [s]', low=0.0, high=2.0)
    reversal_hold_s: float = setting(
        0.3, 'no integration for this long after the friction direction reversed (the knots '
        'stick) [s]', low=0.0, high=5.0)
    settle_tolerance_rad: float = setting(
        0.0015, 'the goal counts as reached when short of it by at most this (and past it '
        'by at most overshoot_tolerance_rad) [rad]', low=1e-5, high=0.5)
    settle_window_s: float = setting(
        0.3, 'reached (closed loop) or the tensions at their setpoints (feedforward only) '
        'this long: settled [s]', low=0.0, high=10.0)
    tension_tolerance_n: float = setting(
        0.03, 'feedforward only: settled once the tensions are this close to the setpoints '
        '[N]', low=1e-4, high=5.0)
    tip_timeout_s: float = setting(
        0.5, 'a tracked tip older than this counts as lost [s]', low=0.01, high=10.0)
    stream_camera_grace_s: float = setting(
        1.0, 'a stream goes on by the feedforward alone while the tracked tip is late, up '
        'to this long; then it holds too [s]', low=0.0, high=10.0)
    tension_timeout_s: float = setting(
        0.5, 'a tension older than this counts as unknown [s]', low=0.01, high=10.0)
    feedback: bool = setting(True, 'use the tracked tip (false: feedforward only)')
    estimate: bool = setting(True, 'refit E and the friction online from settled '
                             '(tension, tracked tip) pairs')

    def check(self) -> None:
        if self.pretension_n >= self.max_tension_n:
            raise ConfigError(f'pretension_n ({self.pretension_n}) must be below '
                              f'max_tension_n ({self.max_tension_n})')



TAKE_UP_FADE_RAD = 0.1


def antagonist_take_up_n(stream: bool, command_rad: float, unbent_rad: float,
                         take_up_n: float, take_up_rad: float) -> float:
    """The least tension the antagonist of a stream is held at [N] (0: none).

    Unbending, the antagonist's path shortens: at its zero setpoint it falls slack, more
    with every degree toward straight, and slack it cannot pull when the stream crosses
    over until it is reeled in, by at most (setpoint + max_overshoot_n) / stiffness per
    tension reading (servo_node's overshoot bound: 2 mm of slack took 1.7 s on a busy PC).
    So the antagonist is kept ``take_up_n`` taut while a stream unbends (``unbent_rad``:
    how far it came back toward straight since it turned) and while it is within
    ``take_up_rad`` of straight, where it may cross over; it reels in as its path
    shortens. Taken up and let go over ``TAKE_UP_FADE_RAD`` (a step would jerk the shape;
    the agonist makes up for the antagonist's measured tension). Steps are not streams:
    they dip and approach at rest.
    """
    if not stream:
        return 0.0
    near = 1.0 - (abs(command_rad) - take_up_rad) / TAKE_UP_FADE_RAD
    return take_up_n * min(max(near, unbent_rad / TAKE_UP_FADE_RAD, 0.0), 1.0)


@dataclass
class Goal:
    """An accepted goal (SI, scan_base)."""

    angle_rad: float
    tip_m: np.ndarray                # (2,) x, z: where the model puts the tip at the goal
    source: str                      # 'bending' or 'tip'
    number: int
    received_s: float
    requested_tip_m: np.ndarray | None = None   # a tip goal as asked
    projection_distance_m: float = 0.0


@dataclass
class Output:
    """What one update decided."""

    setpoints_n: dict[str, float] | None     # None: send nothing
    mode: str
    message: str = ''
    saturated: str = ''                      # '' or the bound ('tension_limit', ...)


class ShapeController:
    """Bending-angle control through tension setpoints (see the module docs)."""

    def __init__(self, shape_map: ShapeMap, config: ShapeControllerConfig | None = None) -> None:
        self.config = cfg = config or ShapeControllerConfig()
        cfg.check()
        self.map = shape_map
        self.ref = Reference(cfg)
        self.feedback = cfg.feedback
        self.goal: Goal | None = None
        self.goals = 0
        self.refused = self.refused_reason = ''
        self.mode, self.message = IDLE, 'no goal'
        self.saturated = ''
        self.settled = False
        self.reapproaches = 0
        self.measured_rad = self.off_curve_m = self.error_rad = self.tip_error_m = math.nan
        self.command_rad = 0.0
        self.predicted_strain = 0.0
        self.setpoints_n: dict[str, float] | None = None
        self.model_error = {LOADING: 0.0, UNLOADING: 0.0}     # tracked / model angle - 1
        self.integral_rad = 0.0
        self.pending_map: ShapeMap | None = None
        self.estimate_info: dict[str, Any] = {}
        self._pending_info: dict[str, Any] = {}
        self._last_t: float | None = None
        self._closed_goal = False          # this goal has seen a tracked tip
        self._stuck = False                # the knots hold a shape of the other branch
        self._observed = False             # a rest has shown the model's error
        self._last_tip_time: float | None = None
        self._tip_seen_s: float | None = None   # capture time of the newest tracked tip
        self._tensions: deque[tuple[float, float, float]] = deque(maxlen=100)
        self.tension_lag = TensionLag(max_lag_s=max(cfg.max_lead_s, cfg.lead_s),
                                      initial_s=cfg.lead_s)
        self._close_since: float | None = None    # tensions at their setpoints since
        self._rest_from = -math.inf        # tips captured from here on judge the rest
        self._rest_tips: deque[tuple[float, float, float, float]] = deque(maxlen=200)
        self._reached_at: float | None = None
        self._dip_since: float | None = None
        self._dip_deepened = 0
        self._reapproach_due = True
        self._sampled_rest = -math.inf
        self._pair: PairSample | None = None
        self._u_command: float | None = None
        self._phase: tuple[float, int] | None = None
        self._u_extreme: float | None = None
        self._excess = 0.0
        self._smoothed: float | None = None
        self._holding_tension: float | None = None
        self._raw_peak = -math.inf
        self._angle_peak: float | None = None
        self._held_side = 0.0

    @property
    def reference_rad(self) -> float:
        """Where the reference is now (the ramp or stream toward the goal) [rad]."""
        return self.ref.angle

    @property
    def branch(self) -> int:
        return self.ref.branch

    # ------------------------------------------------------------------ goals
    def set_goal_angle(self, angle_rad: float, now_s: float) -> Goal:
        """Accept a bending-angle goal, or raise UnreachableGoalError / ValueError."""
        angle = float(angle_rad)
        self.map.check_angle(angle)          # safety rule 3: refuse, never clip
        return self._accept(angle, None, 0.0, 'bending', now_s)

    def set_goal_tip(self, tip_m: Sequence[float], now_s: float) -> Goal:
        """Accept the reachable tip nearest to a tip goal ((x, z) or (x, y, z) [m])."""
        on = self.map.project_tip(tip_m)     # raises beyond the reachable set
        self.map.check_angle(on.angle_rad)
        goal = np.asarray([float(v) for v in tip_m], dtype=float)
        goal = goal[[0, 2]] if goal.size == 3 else goal
        return self._accept(on.angle_rad, goal, on.distance_m, 'tip', now_s)

    def refuse(self, error: Exception) -> None:
        """Record a refused goal (the node calls this with the error it caught)."""
        if isinstance(error, UnreachableGoalError):
            self.refused_reason, self.refused = shape_safety.goal_problem(error)
        else:
            self.refused_reason, self.refused = 'invalid', str(error)

    def _accept(self, angle: float, requested: np.ndarray | None, distance: float,
                source: str, now: float) -> Goal:
        goal = self.goal
        if goal is not None and angle == goal.angle_rad and not self.ref.stream \
                and source == goal.source:
            goal.received_s = self.ref.goal_time = now   # the same goal again: keep at it
            return goal
        streaming = goal is not None and self.ref.is_stream(angle)
        if not (streaming and self.ref.stream):
            # a new motion (a step, or the first goal of a stream): the hold's integral
            # was right at the goal it was found at only (carried into a stream it would
            # turn with the side and push it the wrong way across straight)
            if self.pending_map is not None and self.feedback:
                self._swap_map()
            self.integral_rad = 0.0
        if streaming:
            self.ref.follow(angle, now)
        else:
            self.ref.step(angle, now, self._aim(angle))
            self._closed_goal = False
            self._dip_since, self._dip_deepened = None, 0
        self._reapproach_due = True
        self.goals += 1
        self.goal = Goal(angle, self.map.tip_for_angle(angle, LOADING), source, self.goals, now,
                         requested, distance)
        self.refused = self.refused_reason = ''
        self.reapproaches = 0
        self._unsettle()
        return self.goal

    def _unsettle(self) -> None:
        self.settled = False
        self._reached_at = None
        self._rest_tips.clear()

    def stop(self) -> None:
        """Drop the goal: nothing is sent until the next goal."""
        self.goal = None
        self.ref.stop()
        self.mode, self.message = IDLE, 'stopped: no goal'
        self.setpoints_n = None
        self._unsettle()

    def reset(self, shape_map: ShapeMap | None = None) -> None:
        """Stop, forget the corrections (and take ``shape_map``, e.g. the nominal one)."""
        self.stop()
        self.model_error = {LOADING: 0.0, UNLOADING: 0.0}
        self.integral_rad = 0.0
        self._observed = False
        self.pending_map = None
        if shape_map is not None:
            self.map = shape_map
            self.estimate_info = {}

    def set_feedback(self, enabled: bool) -> None:
        self.feedback = bool(enabled)

    def offer_map(self, shape_map: ShapeMap, info: dict[str, Any] | None = None) -> None:
        """A refitted model's map: taken at the next step goal (at once when idle), so a
        goal being held is not disturbed by the change of its measured angle; with the
        feedback switched off it waits until it is on again (feedforward only means the
        nominal model: the estimator learns, the feedforward does not use it yet)."""
        self.pending_map = shape_map
        self._pending_info = dict(info or {})
        if self.goal is None and self.feedback:
            self._swap_map()

    def _swap_map(self) -> None:
        self.map, self.pending_map = self.pending_map, None
        self.estimate_info = self._pending_info
        self.model_error = {LOADING: 0.0, UNLOADING: 0.0}

    # ------------------------------------------------------------------ the cycle
    def update(self, now_s: float, tip_m: Sequence[float] | None = None,
               tip_time_s: float | None = None,
               tensions_n: dict[str, float] | None = None,
               tension_time_s: float | None = None) -> Output:
        """One control step at ``now_s``: the newest tracked tip (captured at ``tip_time_s``)
        and tensions (measured at ``tension_time_s``), each None when there is none. Times
        are on one monotonic clock."""
        cfg = self.config
        dt = 0.0 if self._last_t is None else min(max(now_s - self._last_t, 0.0), 0.2)
        self._last_t = now_s
        tensions_fresh = tensions_n is not None and tension_time_s is not None \
            and now_s - tension_time_s <= cfg.tension_timeout_s
        if tensions_fresh and (not self._tensions or tension_time_s > self._tensions[-1][0]):
            self._tensions.append((tension_time_s, float(tensions_n.get(CABLE_A, math.nan)),
                                   float(tensions_n.get(CABLE_B, math.nan))))
            self.tension_lag.measured(tension_time_s, tensions_n)
            self.ref.stream_lead_s = min(max(cfg.lead_s, self.tension_lag.lag_s),
                                         max(cfg.max_lead_s, cfg.lead_s))
        if tip_m is not None and tip_time_s is not None:
            self._tip_seen_s = tip_time_s
        if self.goal is None:
            self.mode, self.message = IDLE, 'no goal'
            return Output(None, IDLE, self.message)
        tip_fresh = tip_m is not None and tip_time_s is not None \
            and now_s - tip_time_s <= cfg.tip_timeout_s
        if tip_fresh and self.feedback:
            self._closed_goal = True
        closed = self.feedback and self._closed_goal
        moving = not self.ref.at_rest or self.ref.angle != self.ref.target
        lost = not tip_fresh and (not self.ref.stream or tip_time_s is None or
                                  now_s - tip_time_s > cfg.stream_camera_grace_s)
        if closed and lost and moving and self.setpoints_n is not None:
            self.mode = HOLDING
            self.message = 'camera lost during a move: holding the last setpoints'
            self.settled = False
            return Output(dict(self.setpoints_n), HOLDING, self.message, self.saturated)
        self._track_tensions(tensions_n if tensions_fresh else None, tension_time_s)
        measured = None
        new_tip = False
        if tip_fresh:
            measured = self._measure(np.asarray(tip_m, dtype=float), tip_time_s)
            new_tip = self._last_tip_time is None or tip_time_s > self._last_tip_time
            if new_tip and tip_time_s >= self._rest_from:
                self._rest_tips.append((tip_time_s, measured, float(tip_m[0]),
                                        float(tip_m[-1])))
            if tensions_fresh:
                self._track_holding_tension(measured, tensions_n)
        else:
            self.measured_rad = self.off_curve_m = self.tip_error_m = math.nan
            self.error_rad = math.nan
        self._move(now_s, dt, measured if closed else None)
        if closed and new_tip:
            tip_dt = 0.0 if self._last_tip_time is None else \
                min(tip_time_s - self._last_tip_time, 0.2)
            self._observe(tip_time_s, tip_dt, measured)
            if self.ref.stream:
                self._stream_integral(now_s, tip_dt, measured, tip_time_s)
        if tip_fresh:
            self._last_tip_time = tip_time_s
        if closed and self.ref.at_rest:
            self._hold(now_s)
        elif tip_fresh and not self.feedback and self.ref.at_rest and self.config.estimate:
            steady = self._steady()                 # the estimator learns all the same
            if steady is not None:
                self._take_pair(steady, observe=False)
        output = self._command()
        self._update_settled(now_s, closed)
        if output.mode != FAULT:
            self.mode = CLOSED_LOOP if closed and tip_fresh else FEEDFORWARD
            if self.mode == FEEDFORWARD:
                self.message = ('feedforward only: feedback switched off' if not self.feedback
                                else 'feedforward only: no tracked tip')
            else:
                self.message = 'closed loop'
            if self.saturated:
                self.message += f'; saturated at the {self.saturated.replace("_", " ")}'
            output.mode, output.message = self.mode, self.message
        return output

    def _track_tensions(self, tensions: dict[str, float] | None, at: float | None) -> None:
        """Since when the tensions are at the setpoints sent (``integrate_band_n``; away
        again beyond twice that)."""
        band = self.config.integrate_band_n
        if tensions is None or self.setpoints_n is None:
            self._close_since = None
            return
        error = max(abs(tensions.get(c, math.inf) - v) for c, v in self.setpoints_n.items())
        if error <= band:
            if self._close_since is None:
                self._close_since = at
                self._rest_from = max(self._rest_from, at)
        elif error > 2.0 * band:
            self._close_since = None

    def _move(self, now: float, dt: float, measured: float | None) -> None:
        """The reference: a dip left once the knots slid, a stream's release approached
        again once it ends, then the motion itself."""
        cfg, ref, goal = self.config, self.ref, self.goal
        if ref.at_rest and ref.branch == UNLOADING and goal.angle_rad != 0.0 \
                and now - ref.last_move >= cfg.reapproach_after_s and self._reapproach_due:
            self._reapproach_due = False            # once: a goal held after a release
            self._reapproach()
        if ref.at_dip and self._dip_done(now, measured):
            ref.leave_dip()
        if ref.advance(now, dt):
            self._rest_from = now + cfg.response_s
            self._rest_tips.clear()
            self._reached_at = None
            self._sampled_rest = -math.inf
            if ref.at_dip and self._dip_since is None:
                self._dip_since = now

    def _dip_done(self, now: float, measured: float | None) -> bool:
        """At the dip of a one-sided approach: may the approach go on?

        Once the tracked tip is measurably below the goal (the knots slid back); a dip the
        tip does not follow once it is still (the model's release branch is off) is
        deepened by ``undershoot_rad``. Without a tracked tip: once the tensions are at the
        dip's setpoints (or after ``dip_timeout_s``).
        """
        cfg = self.config
        if self._dip_since is None:
            self._dip_since = now
        goal = abs(self.goal.angle_rad)
        dip = abs(self.ref.waypoints[0])
        waited = now - self._dip_since
        if measured is None:
            arrived = self._close_since is not None and now - self._close_since >= cfg.response_s
            return arrived or waited >= cfg.dip_timeout_s
        if abs(measured) <= goal - 0.5 * cfg.undershoot_rad or dip == 0.0 and \
                self._steady() is not None:
            return True
        if dip > 0.0 and (self._steady() is not None or waited >= cfg.dip_timeout_s):
            if self._dip_deepened >= cfg.max_reapproaches:
                return True                          # give up: approach from here
            self._dip_deepened += 1
            self.ref.deepen_dip()
            self._dip_since = None
        return False

    def _reapproach(self, overshoot: float = 0.0) -> None:
        """Approach the goal again from below, ``overshoot`` lower than last time.

        The hold's corrections are folded into the reference first (the reference becomes
        the angle the present command is for), so the dip starts where the tip is and the
        new aim is the old one less the overshoot."""
        ref, side = self.ref, self.ref.side or 1.0
        factor = 1.0 + self.model_error[ref.branch]
        ref.angle += side * self.integral_rad * factor
        self.integral_rad = 0.0
        aim = side * max(abs(ref.angle) - overshoot * factor, 0.0)
        if overshoot == 0.0:
            aim = self._aim(self.goal.angle_rad)
        ref.reapproach(self.goal.angle_rad, aim)
        self.reapproaches += 1
        self._dip_since, self._dip_deepened = None, 0
        self._unsettle()

    # ------------------------------------------------------------------ measurement
    def _measure(self, tip: np.ndarray, tip_time: float) -> float:
        """The bending angle of a tracked tip: on the present branch's tip curve, unless
        the other branch's curve is clearly nearer (``stuck_margin_m``): then the knots
        still hold a shape of the other branch and that curve says the angle."""
        here = self.map.nearest(tip, self.ref.branch)
        other = self.map.nearest(tip, -self.ref.branch)
        self._stuck = other.distance_m + self.config.stuck_margin_m < here.distance_m
        on = other if self._stuck else here
        self.measured_rad, self.off_curve_m = on.angle_rad, on.distance_m
        self.tip_error_m = float(np.linalg.norm(on.tip_m - self.goal.tip_m)) \
            if not self.ref.stream else math.nan
        self.error_rad = (self.ref.at(tip_time) if self.ref.stream else self.goal.angle_rad) \
            - on.angle_rad
        return on.angle_rad

    def _steady(self) -> tuple[float, float, float] | None:
        """(angle, x, z) of the tracked tip at rest: the mean over the last
        ``still_window_s`` of capture time, once the tip stayed within
        ``still_tolerance_rad`` that long (tips captured after the motion and after the
        tensions arrived); None before."""
        cfg = self.config
        tips = self._rest_tips
        if self._close_since is None or len(tips) < 2:
            return None
        last = tips[-1][0]
        if tips[0][0] > last - cfg.still_window_s:
            return None                              # not that long yet
        recent = [t for t in tips if t[0] >= last - cfg.still_window_s]
        angles = [t[1] for t in recent]
        if len(recent) < 2 or max(angles) - min(angles) > cfg.still_tolerance_rad:
            return None
        mean = np.mean(np.asarray(recent)[:, 1:], axis=0)
        return float(mean[0]), float(mean[1]), float(mean[2])

    def _tension_at(self, t: float) -> tuple[float, float] | None:
        """The measured tensions at time ``t`` (linear between samples), or None."""
        hist = self._tensions
        if not hist or t > hist[-1][0] + self.config.tension_timeout_s or t < hist[0][0]:
            return None
        if t >= hist[-1][0]:
            return hist[-1][1], hist[-1][2]
        i = bisect.bisect_right([h[0] for h in hist], t)
        (t0, a0, b0), (t1, a1, b1) = hist[i - 1], hist[i]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return a0 + w * (a1 - a0), b0 + w * (b1 - b0)

    def _observe(self, tip_time: float, dt: float, measured: float) -> None:
        """The model's error from a tip captured while the knots slide and the tensions
        measured at that moment (see the module docs)."""
        cfg, ref = self.config, self.ref
        if not ref.stream:
            return          # steps: from the rests (_observe_rest), free of the loops' timing
        if self._stuck or self._last_t - ref.reversed_at < cfg.reversal_hold_s:
            return
        if tip_time < ref.motion_start or tip_time > ref.last_move:
            return          # at rest the knots stick as the tension wanders: no information
        tensions = self._tension_at(tip_time)
        if tensions is None or not all(math.isfinite(v) for v in tensions):
            return
        model = self.map.angle_for_u(tensions[0] - tensions[1], ref.branch)
        if abs(model) < cfg.observer_min_rad or model * measured <= 0.0:
            return
        ratio = measured / model - 1.0
        if not abs(ratio) < cfg.max_model_error:
            return
        weight = min(1.0, dt / cfg.observer_time_s) if cfg.observer_time_s > 0 else 1.0
        self.model_error[ref.branch] += weight * (ratio - self.model_error[ref.branch])

    # ------------------------------------------------------------------ corrections
    def _stream_integral(self, now: float, dt: float, measured: float,
                         tip_time: float) -> None:
        """Streaming: the error against the reference when the tip was captured, within
        ``integral_band_rad`` (larger ones are transients), not after a reversal."""
        cfg = self.config
        reference = self.ref.at(tip_time)
        side = self.ref.side or 1.0
        error = (reference - measured) * side       # > 0: not bent far enough
        if now - self.ref.reversed_at < cfg.reversal_hold_s or self._stuck \
                or abs(error) > cfg.integral_band_rad:
            return
        step = cfg.integral_gain_per_s * dt * error
        if not (self.saturated and step > 0):      # anti-windup
            self.integral_rad += step

    def _hold(self, now: float) -> None:
        """At rest on a goal: judge the still tip (see the module docs)."""
        cfg = self.config
        goal = self.goal.angle_rad
        if self.ref.branch == UNLOADING and goal != 0.0:
            return                                  # a re-approach is due, not a correction
        steady = self._steady()
        if steady is None:
            return
        angle = steady[0]
        self._take_pair(steady)
        if goal == 0.0:
            self._reach(now)
            return
        side = math.copysign(1.0, goal)
        short = (goal - angle) * side
        if short > cfg.settle_tolerance_rad:
            if self.saturated:
                return                              # anti-windup: no further into the bound
            # the command is in the model's angles: the rig bends (1 + model error) as far
            nudge = short if short <= cfg.nudge_full_rad else \
                max(cfg.nudge_full_rad, cfg.nudge_gain * short)
            self.integral_rad += nudge / (1.0 + self.model_error[LOADING])
            self._reached_at = None
            self._rest_from = now + cfg.response_s  # judge again once the tip followed
            self._rest_tips.clear()
        elif short < -self._overshoot_tolerance() and self.reapproaches < cfg.max_reapproaches:
            self._reapproach(-short)                # aim lower by the overshoot
        else:
            self._reach(now)

    def _overshoot_tolerance(self) -> float:
        """How far past the goal a still tip may be. Until the estimator has fitted the
        model, the tracked angle is read on a tip curve a wrong friction bends (0.4 deg
        at 60 deg for the default mismatch): ``first_overshoot_fraction`` of the goal then,
        so a reading error is not approached again and again."""
        cfg = self.config
        if self.estimate_info.get('estimated'):
            return cfg.overshoot_tolerance_rad
        return max(cfg.overshoot_tolerance_rad,
                   cfg.first_overshoot_fraction * abs(self.goal.angle_rad))

    def _reach(self, now: float) -> None:
        if self._reached_at is None:
            self._reached_at = now

    # ------------------------------------------------------------------ the command
    def _command(self) -> Output:
        """Feedforward of the corrected command on the present branch, saturated, checked."""
        cfg, ref = self.config, self.ref
        branch = ref.branch
        reference = ref.angle + ref.lead
        side = ref.side or 1.0
        nominal = reference / (1.0 + self.model_error[branch])
        command = nominal + side * self.integral_rad
        lo, hi = self.map.u_range(branch)
        bound_low, bound_high = self.map.bounds(branch)
        margin = 1e-6
        limit_lo = lo + (margin if bound_low.reason == 'tension_limit' else 0.0)
        limit_hi = hi - (margin if bound_high.reason == 'tension_limit' else 0.0)
        u = self._monotone(self.map.u_for_angle(command, branch), side, branch)
        command = self.map.angle_for_u(u, branch)
        saturated = ''
        if command >= self.map.angle_for_u(limit_hi, branch):
            u, saturated = limit_hi, bound_high.reason
        elif command <= self.map.angle_for_u(limit_lo, branch):
            u, saturated = limit_lo, bound_low.reason
        if saturated:                               # back-calculate the integral
            self.integral_rad = side * (self.map.angle_for_u(u, branch) - nominal)
        self.saturated = saturated
        self.command_rad = self.map.angle_for_u(u, branch)
        self._u_command = u
        if self._reached_at is not None and branch == LOADING and u != 0.0:
            u -= math.copysign(self._hold_release(u), u)
        ta, tb = self.map.tensions(u)
        guard = antagonist_take_up_n(ref.stream, reference, ref.unbent_rad, cfg.take_up_n,
                                     cfg.take_up_rad)
        agonist, antagonist = (ta, tb) if side > 0 else (tb, ta)
        taken_up = max(antagonist, guard)
        make_up = 0.0 if ref.at_rest else self._antagonist_excess(side)
        if make_up != 0.0 and u != 0.0:          # the agonist makes up for it
            agonist = min(max(agonist + make_up, self.map.pretension_n),
                          cfg.max_tension_n - 1e-6)
        ta, tb = (agonist, taken_up) if side > 0 else (taken_up, agonist)
        setpoints = {CABLE_A: ta, CABLE_B: tb}
        strain = self.map.strain_for_u(u, branch)
        problem = shape_safety.check_setpoints(setpoints, cfg.max_tension_n, strain,
                                               self.map.strain_limit)
        if problem:
            self.mode, self.message = FAULT, f'setpoint withheld: {problem}'
            held = None if self.setpoints_n is None else dict(self.setpoints_n)
            return Output(held, FAULT, self.message, saturated)
        self.setpoints_n = setpoints
        self.predicted_strain = strain
        self.tension_lag.sent(self._last_t, setpoints)
        return Output(dict(setpoints), '', '', saturated)

    def _aim(self, goal: float) -> float:
        """Where a step's ramp ends: short of the goal (a goal overshot costs a renewed
        approach, one fallen short a pull at rest), by ``first_approach_margin`` until a rest
        has shown the model's error, by ``approach_margin`` after. Without the feedback to
        pull the rest in (switched off, or no tracked tip when the goal comes) the ramp
        ends at the goal: the feedforward alone aims at it."""
        cfg = self.config
        if not (self.feedback and self._tip_is_fresh()):
            return goal
        margin = cfg.approach_margin if self._observed else cfg.first_approach_margin
        return goal * (1.0 - margin)

    def _tip_is_fresh(self) -> bool:
        """A tracked tip arrived within ``tip_timeout_s`` of the last cycle."""
        return self._tip_seen_s is not None and self._last_t is not None and \
            self._last_t - self._tip_seen_s <= self.config.tip_timeout_s

    def _antagonist_excess(self, side: float) -> float:
        """How far the antagonist's measured tension is off its own setpoint [N].

        While the manipulator bends, the antagonist's path lengthens (or, unbending,
        shortens) and its tension loop lags behind paying it out (taking it in); the
        bending follows the tension difference, so the agonist is asked for that much more
        (less), within +-``max_antagonist_excess_n``, filtered.
        """
        cfg = self.config
        if not self._tensions or cfg.max_antagonist_excess_n <= 0.0 or \
                self._last_t - self._tensions[-1][0] > cfg.tension_timeout_s:
            return 0.0
        _, ta, tb = self._tensions[-1]
        measured = tb if side > 0 else ta
        if not math.isfinite(measured):
            return 0.0
        limit = cfg.max_antagonist_excess_n
        raw = min(max(measured - self.map.pretension_n, -limit), limit)
        self._excess += 0.3 * (raw - self._excess)          # ~0.06 s at 50 Hz: less noise
        return self._excess

    def _monotone(self, u: float, side: float, branch: int) -> float:
        """The agonist tension moves only the way of its friction branch (pulled while
        loading, released while unloading) until the branch changes: a correction that
        turned it back would make the knots stick mid-move."""
        phase = (side, branch)
        along = u * side
        if phase == self._phase and self._u_extreme is not None and not self.ref.at_rest:
            along = max(along, self._u_extreme) if branch == LOADING else \
                min(along, self._u_extreme)
        self._phase, self._u_extreme = phase, along
        return along * side

    def _hold_release(self, u: float) -> float:
        """How far below the settled tension to hold [N]: a fraction of the friction band.

        Held exactly at the tension that brought the tip there, the tension loop's dither
        on the load cells' noise would now and then pull a little further, and the knots
        would let the tip creep on; a little below it, the dither only releases, which the
        sticking knots do not follow (the band between the branches is 64 mN at 30 deg).
        """
        angle = self.map.angle_for_u(u, LOADING)
        band = abs(u - self.map.u_for_angle(angle, UNLOADING))
        return min(self.config.hold_release_n, self.config.hold_release_fraction * band)

    def _update_settled(self, now: float, closed: bool) -> None:
        cfg, ref = self.config, self.ref
        if not ref.at_rest:
            self.settled = False
            return
        if closed:
            self.settled = self._reached_at is not None and \
                now - self._reached_at >= cfg.settle_window_s
        else:   # feedforward only: the tensions at their setpoints for the window
            self.settled = self._close_since is not None and \
                now - max(self._close_since, ref.last_move) >= cfg.settle_window_s

    # ------------------------------------------------------------------ the estimator's pairs
    def _track_holding_tension(self, measured: float, tensions: dict[str, float]) -> None:
        """The agonist tension the knots hold the present shape with.

        Pulled, the knots slide until the tension stops rising; released a little (the
        tension loop overshooting and coming back, a hold, a dip the tip did not follow)
        they stick and keep the shape the highest tension made. So it is the highest
        (smoothed) tension since the knots last slid back, which the tracked angle shows:
        a drop of more than half ``undershoot_rad`` from its peak.
        """
        side = self.ref.side or 1.0
        agonist = tensions.get(CABLE_A if side > 0 else CABLE_B, math.nan)
        if not math.isfinite(agonist):
            return
        self._smoothed = agonist if self._smoothed is None or side != self._held_side \
            else self._smoothed + 0.3 * (agonist - self._smoothed)
        magnitude = measured * side
        slid_back = self._angle_peak is not None and \
            magnitude < self._angle_peak - 0.5 * self.config.undershoot_rad
        if side != self._held_side or slid_back or self._holding_tension is None:
            self._held_side = side
            self._holding_tension, self._angle_peak = self._smoothed, magnitude
            self._raw_peak = agonist
        else:
            self._holding_tension = max(self._holding_tension, self._smoothed)
            self._angle_peak = max(self._angle_peak, magnitude)
            self._raw_peak = max(self._raw_peak, agonist)

    def _take_pair(self, steady: tuple[float, float, float], observe: bool = True) -> None:
        """At the first still moment of a rest on the loading branch, before the hold:
        the pair (tension holding the shape, tracked tip) for the estimator (and, if
        ``observe``, the model error for the goals to come)."""
        if self._sampled_rest == self.ref.last_move or self._reached_at is not None \
                or self.ref.branch != LOADING or self._stuck or not self._tensions:
            return
        self._sampled_rest = self.ref.last_move
        _, ta, tb = self._tensions[-1]
        if self._holding_tension is not None:
            if self._raw_peak - self._holding_tension > self.config.pair_peak_n:
                return      # a spike the smoothing missed may have made the shape
            if self.ref.side > 0:
                ta = max(ta, self._holding_tension)
            else:
                tb = max(tb, self._holding_tension)
        ta, tb = max(float(ta), 0.0), max(float(tb), 0.0)     # a slack cable reads noise
        angle = self.map.angle_for_u(ta - tb, LOADING)
        if abs(angle) >= self.config.observer_min_rad and math.isfinite(ta + tb):
            self._pair = PairSample(ta, tb, steady[1], steady[2], 1.0, angle)
            if observe:
                self._observe_rest(steady[0], angle)

    def _observe_rest(self, measured: float, model: float) -> None:
        """The model error from a rest (the still tip over the model's angle at the
        tension holding it: no timing involved), for the goals to come: the present command
        is kept (the integral takes the difference)."""
        ratio = measured / model - 1.0
        if model * measured <= 0.0 or not abs(ratio) < self.config.max_model_error:
            return
        reference = self.ref.angle + self.ref.lead
        before = reference / (1.0 + self.model_error[LOADING])
        self.model_error[LOADING] = ratio
        self._observed = True
        after = reference / (1.0 + ratio)
        self.integral_rad += (self.ref.side or 1.0) * (before - after)

    def take_pair(self) -> PairSample | None:
        """The newest (tension, tracked tip) pair for the estimator, once."""
        pair, self._pair = self._pair, None
        return pair

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        """The status as strict-JSON values (unknown numbers are None, never NaN)."""
        def num(v: float | None) -> float | None:
            return float(v) if v is not None and math.isfinite(v) else None

        goal = self.goal
        low, high = self.map.reachable_rad(LOADING)
        return {
            'mode': self.mode, 'message': self.message, 'feedback': self.feedback,
            'goal_number': goal.number if goal else None,
            'goal_source': goal.source if goal else None,
            'goal_rad': num(goal.angle_rad) if goal else None,
            'goal_tip_m': [float(v) for v in goal.tip_m] if goal else None,
            'requested_tip_m': None if goal is None or goal.requested_tip_m is None
            else [float(v) for v in goal.requested_tip_m],
            'projection_distance_m': num(goal.projection_distance_m) if goal else None,
            'reference_rad': num(self.ref.angle), 'command_rad': num(self.command_rad),
            'measured_rad': num(self.measured_rad),
            'error_rad': num(self.error_rad) if goal else None,
            'tip_error_m': num(self.tip_error_m), 'off_curve_m': num(self.off_curve_m),
            'branch': BRANCH_NAMES[self.ref.branch], 'saturated': self.saturated,
            'settled': self.settled, 'reapproaches': self.reapproaches,
            'model_error': {BRANCH_NAMES[b]: num(v) for b, v in self.model_error.items()},
            'integral_rad': num(self.integral_rad),
            'tension_lag_s': num(self.tension_lag.lag_s),
            'stream_lead_s': num(self.ref.stream_lead_s),
            'setpoints_n': None if self.setpoints_n is None else dict(self.setpoints_n),
            'predicted_strain': num(self.predicted_strain),
            'max_tension_n': self.config.max_tension_n,
            'pretension_n': self.map.pretension_n,
            'strain_limit': self.map.strain_limit,
            'reachable_rad': [num(low), num(high)],
            'refused': self.refused, 'refused_reason': self.refused_reason,
            'model': {'youngs_modulus_pa': float(self.map.params.youngs_modulus_pa),
                      'friction_coefficient': float(self.map.params.friction_coefficient),
                      **self.estimate_info},
        }

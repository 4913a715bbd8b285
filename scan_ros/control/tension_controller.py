"""Cable-tension control: move a servo until its cable reaches a setpoint tension, then hold.

Pure Python (no ROS, no I/O): the servo node calls :meth:`TensionController.update` once per
servo cycle with the latest tension reading and the servo's measured cable displacement, and
writes the returned goal displacement (through the spool radius) to the servo.

How it works. The goal is an integrator: it moves at a speed proportional to the tension
error divided by the cable's local stiffness ``dT/dx``, so the tension error decays at a chosen
rate (``bandwidth_per_s``) whatever the stiffness is. The stiffness changes a lot along the way
(about 1 N/mm while the manipulator bends, several N/mm when the routing knots stick after a
reversal, zero while the cable is slack), so it is estimated online from the motion: secants of
(displacement, tension) over at least ``estimator_travel_m`` of travel. A rise of the estimate
is taken at once, a fall only gradually (a slack stretch must not leave a high gain behind when
the cable goes taut), and after each reversal of the motion the estimate starts again from
the stiff stick value. Secants use the position where each new reading arrived (a reading
is new when ``tension_age_s`` went down; pass the age for the best estimate). The goal never
leads the measured position by more than ``max_lead_m`` (anti-wind-up), and moves no faster
than ``max_speed_m_s``.

Overshoot bounded by design. A late cycle (a busy PC) must not let the servo run past the
setpoint: the goal may lead the position the cable had when the newest reading was taken
only as far as that reading allows, ``(setpoint + max_overshoot_n - reading) / k``
(:func:`~.safety_rules.pull_bound_m`), with ``k`` the stiffness estimate but never less
than ``stiffness_initial_n_per_m`` (the cable alone, knots stuck: the stiffest the rig can
be). Releasing mirrors it (so unloading steps do not undershoot either), except toward a
zero setpoint (a cable cannot go below 0 N). The position
at the reading's time comes from a short history of measured positions and the reading's
age, so an old reading allows less. A servo that reaches such a goal has overshot by at
most ``max_overshoot_n`` (if the cable is no stiffer than ``k``), however long the next
cycle takes. A servo already past the bound holds (the goal neither goes on nor turns
back).

Safety contract (the servo node additionally enforces its own rules):

* ``update`` never returns a goal that pulls further than the measured position when the
  reading is missing (``tension_n`` None), stale (``tension_age_s`` greater than
  ``stale_after_s``), not a finite number (a display overload reads inf) or at or above
  ``max_tension_n``. Missing or stale: hold (goal = min(previous goal, position)). Over the
  limit or not finite: back off at ``release_speed_m_s``.
* While tracking, the goal stays within the bound of the newest reading (see above).
* Between readings it pulls at most ``max_blind_travel_m`` beyond the position where the
  newest reading was taken (a reading is new when ``tension_age_s`` went down), so a display
  that stops sending cannot make it pull far before the reading turns stale.
* Setpoints are clamped to [0, ``max_setpoint_n``] (``max_setpoint_n`` < ``max_tension_n``).
* The goal stays within [``min_position_m``, ``max_position_m``].
* After a hold the controller restarts from the measured position (no wind-up).

Displacements are cable pulled in [m] (positive = more tension); tensions in N.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from scan_ros.config import ConfigError, setting
from scan_ros.control.safety_rules import (
    position_span_since,
    pull_bound_m,
    release_bound_m,
)

HISTORY_EXTRA_S = 0.1   # positions are kept for stale_after_s plus this


@dataclass
class TensionControllerConfig:
    """Gains and limits of the tension controller (one instance per cable)."""

    bandwidth_per_s: float = setting(
        18.0, 'rate at which the tension error decays while tracking [1/s]', low=0.1, high=200.0)
    max_speed_m_s: float = setting(0.01, 'top cable speed the controller commands [m/s]',
                                   low=1e-5, high=1.0)
    deadband_n: float = setting(0.008, 'tension error within which the goal stops moving [N]',
                                low=0.0, high=1.0)
    settle_band_n: float = setting(0.05, 'error under which the cable counts as settled [N]',
                                   low=0.0, high=5.0)
    max_lead_m: float = setting(5e-4, 'farthest the goal may lead the measured position [m]',
                                low=1e-6, high=0.05)
    stiffness_min_n_per_m: float = setting(
        300.0, 'lowest cable stiffness the estimate may take (sets the top gain) [N/m]',
        low=1.0, high=1e7)
    stiffness_max_n_per_m: float = setting(
        8000.0, 'highest cable stiffness the estimate may take (sets the lowest gain) [N/m]',
        low=1.0, high=1e8)
    max_overshoot_n: float = setting(
        0.05, 'the goal leads the position of the newest reading by at most (setpoint + this '
        '- reading) / stiffness, the stiffness being the estimate but at least '
        'stiffness_initial_n_per_m: a late cycle overshoots by at most this [N]',
        low=0.0, high=5.0)
    stiffness_initial_n_per_m: float = setting(
        3000.0, 'stiffness assumed at the start and after each reversal, when the knots '
        'stick (about the cable alone) [N/m]', low=1.0, high=1e8)
    estimator_travel_m: float = setting(
        4e-5, 'travel between two stiffness secants [m]', low=1e-7, high=0.01)
    estimator_fall_fraction: float = setting(
        0.3, 'fraction of a lower secant the stiffness estimate moves by', low=0.0, high=1.0)
    max_tension_n: float = setting(10.0, 'at or above this reading: back off [N]',
                                   low=0.0, high=100.0)
    max_setpoint_n: float = setting(9.0, 'setpoints are clamped to this (below max_tension_n) [N]',
                                    low=0.0, high=100.0)
    release_speed_m_s: float = setting(0.002, 'back-off speed above max_tension_n [m/s]',
                                       low=1e-6, high=1.0)
    stale_after_s: float = setting(0.2, 'a reading older than this is stale: hold [s]',
                                   low=0.0, high=60.0)
    max_blind_travel_m: float = setting(
        2.5e-4, 'farthest the goal may pull beyond the position of the newest reading [m]',
        low=1e-6, high=0.05)
    min_position_m: float = setting(-0.02, 'lowest goal displacement [m]', low=-1.0, high=1.0)
    max_position_m: float = setting(0.03, 'highest goal displacement [m]', low=-1.0, high=1.0)

    def check(self) -> None:
        """Cross-field checks (one-line ConfigError)."""
        if self.max_setpoint_n >= self.max_tension_n:
            raise ConfigError('TensionControllerConfig: max_setpoint_n must be below '
                              f'max_tension_n ({self.max_setpoint_n} >= {self.max_tension_n})')
        if not self.stiffness_min_n_per_m <= self.stiffness_max_n_per_m:
            raise ConfigError('TensionControllerConfig: stiffness_min_n_per_m is above '
                              'stiffness_max_n_per_m')
        if self.min_position_m >= self.max_position_m:
            raise ConfigError('TensionControllerConfig: min_position_m must be below '
                              'max_position_m')


# states reported by TensionController.state
TRACKING, HOLDING, STALE, OVER_LIMIT = 'tracking', 'holding', 'stale', 'over_limit'


class TensionController:
    """One cable's tension loop; call :meth:`reset` before the first :meth:`update`."""

    def __init__(self, config: TensionControllerConfig | None = None) -> None:
        self.config = config or TensionControllerConfig()
        self.config.check()
        self.state = HOLDING
        self.settled = False
        self._goal = 0.0
        self._stiffness = self.config.stiffness_initial_n_per_m
        self._anchor: tuple[float, float] | None = None
        self._last_age = math.inf
        self._reading_position = 0.0
        self._direction = 0   # sign of the last tracking motion (+1 pull)
        self._travel_start = 0.0
        self._t = 0.0         # the sum of dt_s: this controller's own clock
        self._history: deque[tuple[float, float]] = deque()   # (t, measured position)

    @property
    def goal_m(self) -> float:
        return self._goal

    @property
    def stiffness_n_per_m(self) -> float:
        """The present estimate of the cable's stiffness dT/dx."""
        return self._stiffness

    @property
    def bound_stiffness_n_per_m(self) -> float:
        """The stiffness the overshoot bound assumes: the estimate, but never less than the
        stick stiffness (the cable alone: nothing on the rig is stiffer)."""
        return max(self._stiffness, self.config.stiffness_initial_n_per_m)

    def reset(self, position_m: float) -> None:
        """Start from the measured displacement (after enabling, a stop or a fault)."""
        self._goal = self._clamp(float(position_m))
        self._anchor = None
        self._last_age = math.inf
        self._reading_position = float(position_m)
        self._direction = 0
        self._travel_start = float(position_m)
        self._stiffness = self.config.stiffness_initial_n_per_m
        self._history.clear()
        self._history.append((self._t, float(position_m)))
        self.state = HOLDING
        self.settled = False

    def hold(self, position_m: float) -> float:
        """Stop where the servo is, pulling no further; returns the goal."""
        self._goal = self._clamp(min(self._goal, float(position_m)))
        self._anchor = None
        self.settled = False
        return self._goal

    def update(self, setpoint_n: float, tension_n: float | None, position_m: float,
               dt_s: float, tension_age_s: float = 0.0) -> float:
        """One control step; returns the goal cable displacement [m]. See the module doc."""
        cfg = self.config
        dt = max(0.0, float(dt_s))
        self._record(float(position_m), dt)
        if tension_n is None or not math.isfinite(tension_age_s) \
                or tension_age_s > cfg.stale_after_s:
            self.state = STALE
            return self.hold(position_m)
        if not math.isfinite(tension_n) or tension_n >= cfg.max_tension_n:
            self.state = OVER_LIMIT
            self.settled = False
            self._anchor = None
            self._goal = self._clamp(min(self._goal, position_m) - cfg.release_speed_m_s * dt)
            return self._goal
        if setpoint_n is None or not math.isfinite(setpoint_n):
            self.state = HOLDING
            return self.hold(position_m)
        if tension_age_s < self._last_age or tension_age_s == 0.0:
            self._reading_position = float(position_m)  # a new reading
            self._estimate(position_m, tension_n)
        self._last_age = tension_age_s
        setpoint = min(max(float(setpoint_n), 0.0), cfg.max_setpoint_n)
        error = setpoint - tension_n
        self.settled = abs(error) <= cfg.settle_band_n
        if abs(error) <= cfg.deadband_n:
            self.state = HOLDING
            return self._goal
        self.state = TRACKING
        direction = 1 if error > 0 else -1
        if direction != self._direction:
            # A reversal after real travel: the routing knots stick and the cable alone is
            # felt, far stiffer than while sliding; assume so until the motion measures
            # otherwise. (After a wiggle the stick zone is as short as the wiggle.)
            if abs(position_m - self._travel_start) > cfg.estimator_travel_m:
                self._stiffness = max(self._stiffness, cfg.stiffness_initial_n_per_m)
                self._anchor = None
            self._direction = direction
            self._travel_start = position_m
        speed = cfg.bandwidth_per_s * error / self._stiffness
        speed = max(-cfg.max_speed_m_s, min(cfg.max_speed_m_s, speed))
        goal = self._goal + speed * dt
        # anti-wind-up: the goal leads the (finite-speed) servo by at most max_lead_m
        goal = max(position_m - cfg.max_lead_m, min(position_m + cfg.max_lead_m, goal))
        # where the cable was when the reading was taken (an old reading allows less)
        lowest, highest = position_span_since(self._history, self._t - max(0.0, tension_age_s))
        stiff, margin = self.bound_stiffness_n_per_m, cfg.max_overshoot_n
        # Past the bound (a reading showed more than the assumed stiffness) the goal holds:
        # it neither goes on nor turns back, which would make the cable oscillate.
        if error > 0:
            goal = min(goal, self._reading_position + cfg.max_blind_travel_m)
            floor = min(self._goal, position_m)            # no release while too low
            goal = max(goal, floor)
            goal = min(goal, max(pull_bound_m(lowest, tension_n, setpoint, stiff, margin),
                                 floor))
        else:
            goal = min(goal, position_m)                   # no pull while too high
            if setpoint > 0.0:         # (nothing to undershoot at 0: a cable is never below)
                floor = release_bound_m(highest, tension_n, setpoint, stiff, margin)
                goal = max(goal, min(floor, position_m))
        self._goal = self._clamp(goal)
        return self._goal

    def _record(self, position_m: float, dt: float) -> None:
        """Keep (time, position) for as long as a reading stays fresh."""
        self._t += dt
        self._history.append((self._t, position_m))
        keep_from = self._t - self.config.stale_after_s - HISTORY_EXTRA_S
        while len(self._history) > 1 and self._history[1][0] <= keep_from:
            self._history.popleft()

    def _estimate(self, position_m: float, tension_n: float) -> None:
        cfg = self.config
        if self._anchor is None:
            self._anchor = (position_m, tension_n)
            return
        x0, t0 = self._anchor
        dx = position_m - x0
        if abs(dx) < cfg.estimator_travel_m:
            return
        secant = (tension_n - t0) / dx
        secant = min(max(secant, cfg.stiffness_min_n_per_m), cfg.stiffness_max_n_per_m)
        if secant >= self._stiffness:
            self._stiffness = secant
        else:
            self._stiffness += cfg.estimator_fall_fraction * (secant - self._stiffness)
        self._anchor = (position_m, tension_n)

    def _clamp(self, goal: float) -> float:
        return min(max(goal, self.config.min_position_m), self.config.max_position_m)

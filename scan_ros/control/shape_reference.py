"""The shape controller's reference: where the bending angle should be now (no ROS).

A goal change of at least ``step_threshold_rad`` is a **step**: the reference ramps there
at ``angle_rate_rad_s``, the last ``approach_band_rad`` at ``approach_rate_rad_s``. A step
toward the straight shape on the same side is **approached from one side**: the reference
first goes ``undershoot_rad`` past the goal (a *dip*, where it waits until the controller
says the knots slid back) and comes back pulling. Smaller changes are a **stream** (a
trajectory, ended ``stream_timeout_s`` after its last goal): the reference follows the
newest goal, extrapolated by the stream's rate for one goal period.

The **lead** is how far the feedforward runs ahead of the reference: ``lead_s`` along the
same path (so the command never turns back where a ramp slows down, and never passes a
dip). The **friction branch** is the way the agonist moves: loading while the command's
magnitude grows, unloading while it shrinks (beyond ``branch_deadband_rad``); a stream
reverses it ``reversal_lead_s`` before its predicted turning point.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any

from scan_ros.control.shape_map import LOADING, UNLOADING


class Reference:
    """The reference of one controller; ``cfg`` is a ShapeControllerConfig."""

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg
        self.angle = 0.0                 # the reference now [rad]
        self.lead = 0.0                  # the feedforward's lead on it [rad]
        self.stream_lead_s = cfg.lead_s  # a stream's lead [s] (the tension loop's lag)
        self.waypoints: deque[float] = deque()
        self.stream = False
        self.goal = 0.0
        self.target = 0.0                # where a step's ramp ends (the goal or just short)
        self.goal_time = -math.inf
        self.rate = 0.0                  # a stream's rate [rad/s]
        self.accel = 0.0                 # ... and its change [rad/s^2]
        self.period = 0.0                # ... and the time between its goals [s]
        self._rate_from = (0.0, -math.inf)   # (goal, arrival) the rate is measured from
        self.side = 0.0                  # +1: cable a is the agonist, -1: cable b
        self.branch = LOADING
        self.reversed_at = -math.inf     # when the branch last reversed
        self.turned_at_rad = 0.0         # |command| when it last turned to unloading
        self.last_move = -math.inf       # when the reference last moved
        self.motion_start = math.inf     # when the present motion began
        self._extreme = 0.0
        self._history: deque[tuple[float, float]] = deque(maxlen=200)

    # -- goals ---------------------------------------------------------------------------------
    def is_stream(self, goal: float) -> bool:
        """Does ``goal`` continue, or begin, a stream (a change smaller than a step)?

        Also after a pause: the first goal of a trajectory from rest is a small change,
        and taken for a step toward straight it would dip ``undershoot_rad`` past itself,
        a release the agonist's tension (moving only the way of its friction branch)
        would then hold for a second. A stream of one goal ends ``stream_timeout_s``
        later; a goal it reached by releasing is then approached again, pulling."""
        return abs(goal - self.goal) < self.cfg.step_threshold_rad

    def step(self, goal: float, now: float, aim: float | None = None) -> None:
        """A step goal: straight there, or past it and back when getting there releases.
        The ramp ends at ``aim`` (the goal, or a little short of it)"""
        self.stream, self.rate, self.accel = False, 0.0, 0.0
        self.goal, self.goal_time = goal, now
        self.target = goal if aim is None else aim
        self.waypoints.clear()
        side = math.copysign(1.0, goal) if goal != 0.0 else 0.0
        inward = side != 0.0 and self.angle * side > abs(self.target) + 1e-12  # toward 0
        if inward and self.cfg.undershoot_rad > 0:
            self.waypoints.append(side * max(abs(goal) - self.cfg.undershoot_rad, 0.0))
        self.waypoints.append(self.target)

    def follow(self, goal: float, now: float) -> None:
        """The next goal of a stream.

        The rate is measured over goals at least ``stream_rate_window_s`` apart in arrival
        time: a busy PC delivers a stream's goals bunched (two a millisecond apart after a
        gap), and the change between those two over that millisecond would be a rate many
        times the stream's, extrapolated and led on (a jump of the command)."""
        dt = now - self.goal_time
        if not self.stream:
            self._rate_from = (self.goal, self.goal_time)
            if dt > 0:
                self.accel, self.period = 0.0, dt
        elif dt > 0:
            self.period = 0.5 * (self.period + dt)
        from_goal, from_time = self._rate_from
        span = now - from_time
        if span > 0 and span >= self.cfg.stream_rate_window_s:
            rate = (goal - from_goal) / span
            if self.stream:
                self.accel += 0.3 * ((rate - self.rate) / span - self.accel)
            self.rate = rate
            self._rate_from = (goal, now)
        self.stream = True
        self.waypoints.clear()
        self.goal, self.goal_time = goal, now
        self.target = goal

    def reapproach(self, goal: float, aim: float | None = None) -> None:
        """Pass ``goal`` toward straight and come back pulling (loading), to ``aim``."""
        side = math.copysign(1.0, goal)
        self.stream = False
        self.target = goal if aim is None else aim
        self.waypoints.clear()
        self.waypoints.append(side * max(abs(goal) - self.cfg.undershoot_rad, 0.0))
        self.waypoints.append(self.target)

    def stop(self) -> None:
        self.waypoints.clear()
        self.stream = False
        self.lead = 0.0

    # -- state ---------------------------------------------------------------------------------
    @property
    def unbent_rad(self) -> float:
        """How far the command came back toward straight since it last turned (0 while
        the branch is loading) [rad]."""
        if self.branch != UNLOADING:
            return 0.0
        return max(self.turned_at_rad - abs(self.angle + self.lead), 0.0)

    @property
    def at_rest(self) -> bool:
        return not self.waypoints and not self.stream

    @property
    def at_dip(self) -> bool:
        return len(self.waypoints) > 1 and self.angle == self.waypoints[0]

    def deepen_dip(self) -> None:
        """Move the dip ``undershoot_rad`` further toward straight (the tip did not follow)."""
        dip = self.waypoints[0]
        side = math.copysign(1.0, self.goal)
        self.waypoints[0] = side * max(abs(dip) - self.cfg.undershoot_rad, 0.0)

    def leave_dip(self) -> None:
        self.waypoints.popleft()

    def at(self, t: float) -> float:
        """The reference at an earlier time ``t`` (e.g. when a tracked tip was captured)."""
        hist = self._history
        if not hist or t >= hist[-1][0]:
            return self.angle
        if t <= hist[0][0]:
            return hist[0][1]
        i = bisect.bisect_right([h[0] for h in hist], t)
        (t0, r0), (t1, r1) = hist[i - 1], hist[i]
        return r0 + (r1 - r0) * (t - t0) / (t1 - t0) if t1 > t0 else r1

    # -- motion --------------------------------------------------------------------------------
    def advance(self, now: float, dt: float) -> bool:
        """Move to ``now`` (waiting at a dip); True if the reference moved."""
        cfg = self.cfg
        before = self.angle
        if self.stream:
            since = now - self.goal_time
            if since > cfg.stream_timeout_s:           # the stream ended
                self.stream = False
                self.angle, self.lead, self.target = self.goal, 0.0, self.goal
            else:
                period = max(self.period, 0.0)
                self.angle = self.goal + self.rate * min(since, period)
                lead_s = self.stream_lead_s
                self.lead = self.rate * (min(since + lead_s, period + lead_s)
                                         - min(since, period))
        else:
            if not self.at_dip:
                self.angle, passed = self.walk(self.angle, dt)
                for _ in range(passed):
                    self.waypoints.popleft()
            ahead, _ = self.walk(self.angle, cfg.lead_s)
            self.lead = ahead - self.angle
        moved = self.angle != before
        if moved:
            if now - self.last_move > 2.0 * max(dt, 1e-3):
                self.motion_start = now
            self.last_move = now
        self._history.append((now, self.angle))
        self._track_branch(now)
        return moved

    def walk(self, start: float, seconds: float) -> tuple[float, int]:
        """Where the reference gets to in ``seconds`` along the waypoints, stopping at a dip;
        and how many final goals it passed."""
        cfg = self.cfg
        fast_rate = cfg.angle_rate_rad_s
        slow_rate = min(cfg.angle_rate_rad_s, cfg.approach_rate_rad_s)
        reference, left, passed = start, seconds, 0
        waypoints = list(self.waypoints)
        while waypoints and left > 0.0:
            target = waypoints[0]
            final = len(waypoints) == 1
            if not final and reference == target:
                break                                    # a dip: wait there
            gap = target - reference
            sign = math.copysign(1.0, gap)
            band = min(cfg.approach_band_rad, abs(gap)) if final else 0.0
            fast = abs(gap) - band
            if fast > 1e-12:                             # at full rate to the band
                if left * fast_rate < fast:
                    return reference + sign * fast_rate * left, passed
                left -= fast / fast_rate
                reference = target - sign * band
                if band > 0.0:
                    continue
            elif band > 0.0:                             # the band, slowly
                if left * slow_rate < abs(gap):
                    return reference + sign * slow_rate * left, passed
                left -= abs(gap) / slow_rate
            reference = target
            if not final:
                break
            waypoints.pop(0)
            passed += 1
        return reference, passed

    def _track_branch(self, now: float) -> None:
        command = self.angle + self.lead
        if self.stream and command != 0.0:
            side = math.copysign(1.0, command)
            rate = side * (self.rate + self.accel * self.cfg.reversal_lead_s)
            want = LOADING if rate >= 0.0 else UNLOADING
            if side != self.side:
                self.side, want = side, LOADING
            if want != self.branch and abs(rate) > 1e-3:
                self.branch, self.reversed_at = want, now
                self._extreme = self.turned_at_rad = abs(command)
            return
        side = math.copysign(1.0, command) if command != 0.0 else self.side
        magnitude = abs(command)
        if side != self.side:
            self.side = side
            if self.branch != LOADING:
                self.reversed_at = now
            self.branch, self._extreme = LOADING, magnitude
            return
        deadband = self.cfg.branch_deadband_rad
        if self.branch == LOADING:
            if magnitude >= self._extreme:
                self._extreme = magnitude
            elif self._extreme - magnitude > deadband:
                self.turned_at_rad = self._extreme
                self.branch, self._extreme, self.reversed_at = UNLOADING, magnitude, now
        elif magnitude <= self._extreme:
            self._extreme = magnitude
        elif magnitude - self._extreme > deadband:
            self.branch, self._extreme, self.reversed_at = LOADING, magnitude, now

"""Run the tip_targets protocol: bending-angle goals through shape_controller_node.

Pure logic, no rclpy: the rig and the controller are reached through :class:`ShapeRigIO`
(the experiment node implements it over topics and services). The first step resets the
controller (nominal model, nothing learnt); each target step switches its feedback on
or off, sends the goal on ``bending/goal`` and samples, every ``poll_period_s``, the tracked
tip, the simulated rig's true tip and the controller's status until the controller reports
the goal settled (then one more ``settle_window_s`` is recorded) or ``settle_timeout_s``
passes. The sinusoid step streams goals ``-A cos(2 pi f t)`` at ``sinusoid_rate_hz`` from
rest at ``-A``. Every step's record carries its time series (``series``) for the report.
Whatever ends the run, :meth:`ShapeRigIO.safe_stop` runs (the controller is stopped first).
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan_ros.experiments.protocols import Step
from scan_ros.experiments.runner import (
    Progress,
    RigIO,
    RigNotFollowingError,
    SettleConfig,
    protocol_run,
)


class ShapeRigIO(RigIO):
    """What the tip_targets runner needs besides :class:`RigIO`."""

    @abc.abstractmethod
    def set_bending_goal(self, angle_rad: float) -> None:
        """Send a bending-angle goal to the shape controller."""

    @abc.abstractmethod
    def controller(self, action: str, value: bool = False) -> bool:
        """'reset', 'stop' or 'feedback' (``value``: on/off); True once it confirmed."""

    @abc.abstractmethod
    def controller_status(self) -> tuple[float, dict[str, Any]] | None:
        """(arrival time on :meth:`now`, the newest shape_controller/status), or None."""

    @abc.abstractmethod
    def true_tip(self) -> tuple[float, np.ndarray, float] | None:
        """(sample time, true tip (x, y, z) [m], true bending angle [rad]) of a simulated
        rig's world; None on the bench."""


@dataclass
class Series:
    """Samples of one step (times from the goal, seconds)."""

    t_s: list[float] = field(default_factory=list)
    tip_m: list[list[float] | None] = field(default_factory=list)         # tracked (x, z)
    true_t_s: list[float] = field(default_factory=list)
    true_tip_m: list[list[float]] = field(default_factory=list)            # (x, z)
    true_angle_rad: list[float] = field(default_factory=list)
    reference_rad: list[float] = field(default_factory=list)               # at true_t_s
    measured_rad: list[float | None] = field(default_factory=list)         # the controller's
    _last_true: float | None = None
    _last_tip: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in vars(self).items() if not k.startswith('_')}


def _mean(values: list) -> list[float] | None:
    values = [v for v in values if v is not None]
    return np.mean(np.asarray(values, dtype=float), axis=0).tolist() if values else None


class TipTargetsRunner:
    """Runs tip_targets steps on a :class:`ShapeRigIO`; returns the records."""

    def __init__(self, steps: list[Step], io: ShapeRigIO, settle: SettleConfig | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        if not steps:
            raise ValueError('the protocol has no steps')
        self.steps = steps
        self.io = io
        self.cfg = settle or SettleConfig()
        self._wall = clock
        self.records: list[dict[str, Any]] = []
        self.state = 'idle'
        self._durations: list[float] = []
        self._phase = ''
        self._feedback: bool | None = None      # the controller's feedback, as confirmed

    def eta_s(self, done: int) -> float:
        left = self.steps[done:]
        per_step = float(np.mean(self._durations[-10:])) if self._durations else 2.0
        sine = sum(s.extra['periods'] / s.extra['frequency_hz'] for s in left
                   if s.extra.get('kind') == 'sinusoid')
        targets = sum(1 for s in left if s.extra.get('kind') != 'sinusoid')
        return per_step * targets + sine

    def _report(self, number: int, state: str, label: str = '', message: str = '') -> None:
        done = max(number - 1, 0) if state == 'running' else number
        self.io.progress(Progress(self.steps[0].protocol, number, len(self.steps),
                                  self.eta_s(done), state, label, message))

    def run(self) -> list[dict[str, Any]]:
        with protocol_run(self):
            in_a_row = 0
            for step in self.steps:
                record = self.run_step(step)
                self.records.append(record)
                # a goal the controller keeps working on is recorded unsettled; a controller
                # that does not answer, or is faulted, fails the run
                working = record.get('mode') in ('closed_loop', 'feedforward', 'holding')
                in_a_row = 0 if record['settled'] or working else in_a_row + 1
                limit = self.cfg.max_unsettled_in_a_row
                if limit and in_a_row >= limit:
                    raise RigNotFollowingError(
                        f'{in_a_row} goals in a row did not settle with the controller idle '
                        f'or faulted (last: {step.label}, controller: {record.get("mode")}, '
                        f'{record.get("message")}): is shape_controller_node running? (see '
                        'its diagnostics)')
        return self.records

    # -- steps ---------------------------------------------------------------------------------
    def _prepare(self, step: Step) -> None:
        io = self.io
        if step.extra.get('reset'):
            if not io.controller('reset'):
                raise RuntimeError('shape_controller/reset did not answer: is '
                                   'shape_controller_node running?')
            self._feedback = None           # set it again after a reset, whatever it was
        feedback = bool(step.extra.get('feedback', True))
        if feedback == self._feedback:
            return              # confirmed for an earlier step: no service round trip
        if not io.controller('feedback', feedback):
            raise RuntimeError('shape_controller/enable_feedback did not answer')
        self._feedback = feedback

    def run_step(self, step: Step) -> dict[str, Any]:
        self._report(step.index + 1, 'running', step.label)
        self.io.step_started(step)
        t0_wall = self._wall()
        self._prepare(step)
        if step.extra.get('kind') == 'sinusoid':
            record = self._sinusoid(step, t0_wall)
        else:
            record = self._target(step, t0_wall)
        if step.extra.get('kind') != 'sinusoid':
            self._durations.append(self._wall() - t0_wall)
        self.io.step_finished(step, record)
        return record

    def _sample(self, series: Series, start: float, reference: Callable[[float], float],
                extremes: dict[str, float]) -> dict[str, Any] | None:
        """Take the new samples since the last call; returns the newest status."""
        io = self.io
        snap = io.snapshot()
        if snap.tip_m is not None and snap.tip_stamp_s is not None \
                and snap.tip_stamp_s != series._last_tip:
            series._last_tip = snap.tip_stamp_s
            series.t_s.append(snap.tip_stamp_s - start)
            series.tip_m.append([float(snap.tip_m[0]), float(snap.tip_m[2])])
        truth = io.true_tip()
        if truth is not None and truth[0] != series._last_true:
            t, tip, angle = truth
            series._last_true = t
            series.true_t_s.append(t - start)
            series.true_tip_m.append([float(tip[0]), float(tip[2])])
            series.true_angle_rad.append(float(angle))
            series.reference_rad.append(reference(t))
        got = io.controller_status()
        status = got[1] if got is not None and got[0] >= start else None
        if status is not None:
            series.measured_rad.append(status.get('measured_rad'))
            for cable, value in (status.get('setpoints_n') or {}).items():
                key = f'max_setpoint_{cable}_n'
                extremes[key] = max(extremes.get(key, 0.0), float(value))
            strain = status.get('predicted_strain')
            if strain is not None:
                extremes['max_predicted_strain'] = max(extremes.get('max_predicted_strain',
                                                                    0.0), float(strain))
        return status

    def _target(self, step: Step, t0_wall: float) -> dict[str, Any]:
        io, cfg = self.io, self.cfg
        goal = float(step.extra['goal_rad'])
        start = io.now()
        io.set_bending_goal(goal)
        series, extremes = Series(), {}
        settled_at: float | None = None
        status: dict[str, Any] = {}
        while True:
            newest = self._sample(series, start, lambda _t: goal, extremes)
            now = io.now()
            if newest is not None and newest.get('goal_rad') is not None \
                    and abs(newest['goal_rad'] - goal) < 1e-9:
                status = newest
                if settled_at is None and newest.get('settled') \
                        and now - start >= cfg.min_dwell_s:
                    settled_at = now
            if settled_at is not None and now - settled_at >= cfg.settle_window_s:
                break
            if now - start >= cfg.settle_timeout_s:
                break
            io.wait(cfg.poll_period_s)
        window_from = (settled_at if settled_at is not None else now - cfg.settle_window_s) \
            - start
        record = self._record(step, series, status, extremes, t0_wall)
        record['settled'] = settled_at is not None
        record['settle_time_s'] = settled_at - start if settled_at is not None else math.nan
        record['tip_m'] = _mean([p for t, p in zip(series.t_s, series.tip_m, strict=True)
                                 if t >= window_from])
        record['true_tip_m'] = _mean([p for t, p in zip(series.true_t_s, series.true_tip_m,
                                                        strict=True) if t >= window_from])
        angles = [a for t, a in zip(series.true_t_s, series.true_angle_rad, strict=True)
                  if t >= window_from]
        record['true_angle_rad'] = float(np.mean(angles)) if angles else math.nan
        record['window_from_s'] = window_from
        for prefix, tip in (('tip', record['tip_m']), ('true_tip', record['true_tip_m'])):
            x, z = tip if tip is not None else (math.nan, math.nan)   # the step table's columns
            record.update({f'{prefix}_x_m': x, f'{prefix}_y_m': 0.0 if tip else math.nan,
                           f'{prefix}_z_m': z})
        return record

    def _sinusoid(self, step: Step, t0_wall: float) -> dict[str, Any]:
        io, cfg = self.io, self.cfg
        amplitude = float(step.extra['amplitude_rad'])
        frequency = float(step.extra['frequency_hz'])
        duration = float(step.extra['periods']) / frequency
        period = 1.0 / float(step.extra['rate_hz'])
        start = io.now()

        def reference(t: float) -> float:
            phase = min(max(t - start, 0.0), duration)
            return -amplitude * math.cos(2.0 * math.pi * frequency * phase)

        series, extremes, status = Series(), {}, {}
        sent = 0
        while True:
            now = io.now()
            if now - start >= duration:
                break
            while sent * period <= now - start:
                io.set_bending_goal(reference(start + sent * period))
                sent += 1
            status = self._sample(series, start, reference, extremes) or status
            io.wait(min(cfg.poll_period_s, period))
        io.set_bending_goal(reference(start + duration))
        hold = io.now()
        while io.now() - hold < cfg.settle_window_s:      # the end, held a moment
            status = self._sample(series, start, reference, extremes) or status
            io.wait(cfg.poll_period_s)
        record = self._record(step, series, status, extremes, t0_wall)
        record.update(settled=True, settle_time_s=math.nan, amplitude_rad=amplitude,
                      frequency_hz=frequency, duration_s=duration, goals_sent=sent + 1)
        return record

    def _record(self, step: Step, series: Series, status: dict[str, Any],
                extremes: dict[str, float], t0_wall: float) -> dict[str, Any]:
        model = status.get('model') or {}
        rec: dict[str, Any] = {
            'index': step.index, 'step': step.index + 1, 'label': step.label,
            'protocol': step.protocol, 'cycle': step.cycle, 'phase': step.extra.get('phase'),
            'kind': step.extra.get('kind'), 'feedback': bool(step.extra.get('feedback')),
            'goal_rad': float(step.extra['goal_rad']), 'start_unix_s': t0_wall,
            'end_unix_s': self._wall(), 'mode': status.get('mode'),
            'message': status.get('message'), 'measured_rad': status.get('measured_rad'),
            'error_rad': status.get('error_rad'), 'saturated': status.get('saturated') or '',
            'reapproaches': status.get('reapproaches'), 'branch': status.get('branch'),
            'goal_tip_m': status.get('goal_tip_m'),
            'model_youngs_modulus_pa': model.get('youngs_modulus_pa'),
            'model_friction_coefficient': model.get('friction_coefficient'),
            'max_tension_n': status.get('max_tension_n'),
            'pretension_n': status.get('pretension_n'),
            'strain_limit': status.get('strain_limit'), 'series': series.as_dict()}
        rec.update(extremes)
        return rec

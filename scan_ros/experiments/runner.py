"""Run a list of steps on a rig: hold each condition until it settles, then record it.

Pure logic, no rclpy: the rig is reached through :class:`RigIO`, which the experiment node
implements over ROS topics and services (and tests may implement directly on a simulated
world). The runner never touches hardware itself; when it ends for any reason (done,
abort, error) it calls :meth:`RigIO.safe_stop` before returning or re-raising.
"""

from __future__ import annotations

import abc
import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scan_ros.config import setting
from scan_ros.experiments.protocols import Step

MIN_SAMPLES = 3   # samples of each stream a settle window must hold


class ExperimentAbortedError(Exception):
    """The operator (or a shutdown) asked the experiment to stop."""


class RigNotFollowingError(RuntimeError):
    """Several steps in a row did not settle: the rig does not follow the protocol."""


def _bending(step: Step) -> str:
    """The cable with the largest setpoint of a step (the bending one)."""
    return max(step.tensions_n, key=lambda c: step.tensions_n[c])


@dataclass
class SettleConfig:
    """When a step counts as settled; every field is an experiment_node parameter."""

    settle_window_s: float = setting(
        0.6, 'the tension and tip must stay within tolerance for this long [s]',
        low=0.05, high=60.0)
    min_dwell_s: float = setting(0.3, 'shortest time at a step before it may settle [s]',
                                 low=0.0, high=60.0)
    settle_timeout_s: float = setting(
        20.0, 'record the step anyway (flagged unsettled) after this long [s]',
        low=0.5, high=600.0)
    tension_tolerance_n: float = setting(
        0.08, 'largest difference of the window-mean tension from the setpoint [N]',
        low=0.001, high=5.0)
    tension_spread_n: float = setting(
        0.08, 'largest peak-to-peak tension within the window [N]', low=0.001, high=5.0)
    tip_tolerance_m: float = setting(
        3e-4, 'largest peak-to-peak tracked tip motion within the window [m]',
        low=1e-6, high=0.05)
    require_tip: bool = setting(True, 'a step settles only with tracked tip samples')
    max_unsettled_in_a_row: int = setting(
        3, 'fail the run after this many steps in a row did not settle (a servo fault, a lost '
        'device); 0 = never', low=0, high=1000)
    poll_period_s: float = setting(0.02, 'how often the runner looks at the measurements [s]',
                                   low=0.001, high=1.0)
    tension_rate_n_s: float = setting(
        2.0, 'setpoints move to a step\'s tension at this rate, so the tension controller '
        'approaches it from one side (an overshoot would reverse the cable and make the '
        'knots stick); 0 = jump [N/s]', low=0.0, high=100.0)
    overshoot_tolerance_n: float = setting(
        0.05, 'a step whose tension went further than this past its setpoint (so the cable '
        'reversed) is flagged overshoot; the report fits the model without such steps [N]',
        low=0.0, high=5.0)
    approach_band_n: float = setting(
        0.2, 'the last part of each setpoint change, taken at approach_rate_n_s [N]',
        low=0.0, high=10.0)
    approach_rate_n_s: float = setting(
        0.5, 'setpoint rate over the last approach_band_n; 0 = jump [N/s]',
        low=0.0, high=100.0)


@dataclass
class Snapshot:
    """The latest measurements as the rig interface holds them (times on ``RigIO.now``)."""

    time_s: float
    tensions_n: dict[str, float] = field(default_factory=dict)
    tension_stamp_s: float | None = None
    tip_m: np.ndarray | None = None
    tip_stamp_s: float | None = None
    backbone_m: np.ndarray | None = None
    servo_positions_rad: dict[str, float] = field(default_factory=dict)
    cable_displacements_m: dict[str, float] = field(default_factory=dict)
    model_tip_m: np.ndarray | None = None
    model_backbone_m: np.ndarray | None = None
    model_stamp_s: float | None = None


@dataclass
class Progress:
    protocol: str
    step: int          # 1-based number of the step in progress (0 before the first)
    steps: int
    eta_s: float
    state: str         # 'running', 'waiting_operator', 'finished', 'aborted', 'failed'
    label: str = ''
    message: str = ''

    def as_dict(self) -> dict[str, Any]:
        """The status as strict JSON values (an unknown time left is None, never NaN)."""
        eta = round(self.eta_s, 1) if math.isfinite(self.eta_s) else None
        return {'protocol': self.protocol, 'step': self.step, 'steps': self.steps,
                'eta_s': eta, 'state': self.state, 'label': self.label,
                'message': self.message}

    def line(self) -> str:
        left = f'{self.eta_s:.0f} s left' if math.isfinite(self.eta_s) else 'time left unknown'
        label = f' ({self.label})' if self.label else ''
        if self.state in ('finished', 'aborted', 'failed'):
            return f'{self.protocol}: {self.state} after step {self.step} of {self.steps}'
        return f'{self.protocol}: step {self.step} of {self.steps}{label}, {left}'


class RigIO(abc.ABC):
    """What the runner needs from the rig."""

    @abc.abstractmethod
    def now(self) -> float:
        """Monotonic time [s] on the clock the snapshot stamps use."""

    @abc.abstractmethod
    def wait(self, seconds: float) -> None:
        """Let ``seconds`` pass; raises ExperimentAbortedError once an abort was requested."""

    @abc.abstractmethod
    def snapshot(self, full: bool = False) -> Snapshot:
        """The latest measurements; ``full`` adds the servo positions, cable displacements
        and backbones (needed only for the record)."""

    @abc.abstractmethod
    def set_tensions(self, setpoints_n: dict[str, float]) -> None:
        """Command the tension controller."""

    @abc.abstractmethod
    def apply_tip_force(self, step: Step) -> None:
        """Apply ``step.tip_force_n``: the simulated rig sets it, the bench asks the operator
        (``step.prompt``) and blocks until confirmed; raises ExperimentAbortedError."""

    @abc.abstractmethod
    def safe_stop(self) -> None:
        """Leave the rig safe: setpoints 0, tip force 0, cables released, torque off."""

    def step_started(self, step: Step) -> None:  # noqa: B027 - optional hook
        """Called before a step's conditions are commanded (e.g. roll the recording)."""

    def step_finished(self, step: Step, record: dict[str, Any]) -> None:  # noqa: B027
        """Called with the step's record (e.g. append it to the step table)."""

    def progress(self, progress: Progress) -> None:  # noqa: B027
        """Progress report (status topic, console)."""


class SettleDetector:
    """Decides when the tensions sit at their setpoints and the tracked tip stands still."""

    def __init__(self, cfg: SettleConfig, setpoints_n: dict[str, float], start_s: float) -> None:
        self.cfg = cfg
        self.setpoints = dict(setpoints_n)
        self.start_s = start_s
        self.tensions: deque[tuple[float, dict[str, float]]] = deque()
        self.tips: deque[tuple[float, np.ndarray]] = deque()
        self._last_tension_stamp: float | None = None
        self._last_tip_stamp: float | None = None

    def add(self, snap: Snapshot) -> None:
        """Take the snapshot's samples that arrived after the step began and are new."""
        stamp = snap.tension_stamp_s
        if stamp is not None and stamp > self.start_s and stamp != self._last_tension_stamp:
            self._last_tension_stamp = stamp
            self.tensions.append((stamp, dict(snap.tensions_n)))
        stamp = snap.tip_stamp_s
        if snap.tip_m is not None and stamp is not None and stamp > self.start_s \
                and stamp != self._last_tip_stamp:
            self._last_tip_stamp = stamp
            self.tips.append((stamp, np.asarray(snap.tip_m, dtype=float)))
        horizon = snap.time_s - self.cfg.settle_window_s
        for buf in (self.tensions, self.tips):
            while len(buf) > MIN_SAMPLES and buf[1][0] <= horizon:
                buf.popleft()

    def _window(self, buf, now: float) -> list:
        """Samples of the last ``settle_window_s``, but at least the last MIN_SAMPLES (a
        slow stream, e.g. a starved camera, still gets judged on a few samples)."""
        inside = [item for item in buf if item[0] >= now - self.cfg.settle_window_s]
        if len(inside) < MIN_SAMPLES:
            inside = list(buf)[-MIN_SAMPLES:]
        return inside

    def problem(self, now: float) -> str:
        """Why the step has not settled yet ('' once it has)."""
        cfg = self.cfg
        if now - self.start_s < max(cfg.min_dwell_s, cfg.settle_window_s):
            return 'dwell'
        if not self.tensions or self.tensions[0][0] > now - cfg.settle_window_s * 0.9:
            return 'too few tension samples since the step began'
        window = self._window(self.tensions, now)
        for cable, target in self.setpoints.items():
            values = [t[cable] for _, t in window if cable in t]
            if len(values) < MIN_SAMPLES:
                return f'too few {cable} tension samples'
            mean = float(np.mean(values))
            if abs(mean - target) > cfg.tension_tolerance_n:
                return f'{cable} tension {mean:.3f} N, setpoint {target:.3f} N'
            if max(values) - min(values) > cfg.tension_spread_n:
                return f'{cable} tension varies by {max(values) - min(values):.3f} N'
        if cfg.require_tip:
            if not self.tips or self.tips[0][0] > now - cfg.settle_window_s * 0.9:
                return 'too few tracked tip samples since the step began'
            tips = np.array([p for _, p in self._window(self.tips, now)])
            if len(tips) < MIN_SAMPLES:
                return 'too few tracked tip samples'
            spread = float(np.max(np.ptp(tips, axis=0)))
            if spread > cfg.tip_tolerance_m:
                return f'tracked tip moves by {spread * 1e3:.2f} mm'
        return ''

    def settled(self, now: float) -> bool:
        return not self.problem(now)

    def summary(self, now: float) -> dict[str, Any]:
        """Window means and spreads; with an empty window (a stream stalled), the newest
        samples taken since the step began."""
        out: dict[str, Any] = {}
        window = self._window(self.tensions, now) or list(self.tensions)[-1:]
        for cable in self.setpoints:
            values = [t[cable] for _, t in window if cable in t]
            out[cable] = (float(np.mean(values)) if values else math.nan,
                          float(np.std(values)) if values else math.nan)
        tips = [p for _, p in (self._window(self.tips, now) or list(self.tips)[-1:])]
        out['tip'] = np.mean(tips, axis=0) if tips else None
        out['tip_std'] = np.std(tips, axis=0) if tips else None
        out['tip_samples'] = len(tips)
        out['tension_samples'] = len(window)
        return out


def _not_following(count: int, step: Step, record: dict[str, Any]) -> str:
    """Why a run stops after ``count`` unsettled steps: the camera or the servos."""
    problem = record.get('settle_problem', '')
    if 'tracked tip' in problem:
        return (f'{count} steps in a row did not settle (last: {step.label}: {problem}): '
                'is the camera tracking the tip? (see camera_node: tracking diagnostics, '
                'or check the camera with camera_track)')
    cable = _bending(step)
    return (f'{count} steps in a row did not settle (last: {step.label}, tension '
            f'{record.get(f"tension_{cable}_n", math.nan):.3f} N for '
            f'{step.tensions_n[cable]:.3f} N): is the servo node tracking the setpoints? '
            '(see its diagnostics)')


def _xyz(prefix: str, value: np.ndarray | None) -> dict[str, float]:
    if value is None:
        return {f'{prefix}_{a}_m': math.nan for a in 'xyz'}
    return {f'{prefix}_{a}_m': float(v) for a, v in zip('xyz', value, strict=True)}


@contextmanager
def protocol_run(runner: Any) -> Iterator[None]:
    """A runner's steps, ended whichever way they end: its ``state`` and last progress
    report (finished, aborted, or failed with the error's first line), then the rig's safe
    stop. ``runner`` has ``state``, ``steps``, ``records``, ``io`` and ``_report``."""
    runner.state = 'running'
    try:
        yield
        runner.state = 'finished'
        runner._report(len(runner.steps), 'finished', message='done')
    except ExperimentAbortedError:
        runner.state = 'aborted'
        runner._report(len(runner.records), 'aborted', message='aborted')
        raise
    except BaseException as exc:
        runner.state = 'failed'
        runner._report(len(runner.records), 'failed', message=str(exc).splitlines()[0]
                       if str(exc) else type(exc).__name__)
        raise
    finally:
        runner.io.safe_stop()


class ProtocolRunner:
    """Runs ``steps`` on ``io``; returns the records of the steps that completed."""

    def __init__(self, steps: list[Step], io: RigIO, settle: SettleConfig | None = None,
                 step_estimate_s: float | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        if not steps:
            raise ValueError('the protocol has no steps')
        self.steps = steps
        self.io = io
        self.cfg = settle or SettleConfig()
        self._wall = clock
        self._estimate = step_estimate_s if step_estimate_s is not None else \
            max(self.cfg.min_dwell_s, self.cfg.settle_window_s) + 1.0
        self.records: list[dict[str, Any]] = []
        self.state = 'idle'
        self._durations: list[float] = []
        self._setpoints: dict[str, float] = {}
        self._approach: dict[str, tuple[float, float]] = {}
        self._overshoot: dict[str, float] = {}

    @property
    def protocol(self) -> str:
        return self.steps[0].protocol

    def eta_s(self, done: int) -> float:
        per_step = float(np.mean(self._durations[-10:])) if self._durations else self._estimate
        return per_step * (len(self.steps) - done)

    def _report(self, number: int, state: str, label: str = '', message: str = '') -> None:
        done = max(number - 1, 0) if state in ('running', 'waiting_operator') else number
        self.io.progress(Progress(self.protocol, number, len(self.steps), self.eta_s(done),
                                  state, label, message))

    def run(self) -> list[dict[str, Any]]:
        """Run every step. Raises ExperimentAbortedError if aborted (after the safe stop)."""
        with protocol_run(self):
            in_a_row = 0
            for step in self.steps:
                record = self.run_step(step)
                self.records.append(record)
                in_a_row = 0 if record['settled'] else in_a_row + 1
                limit = self.cfg.max_unsettled_in_a_row
                if limit and in_a_row >= limit:
                    raise RigNotFollowingError(_not_following(in_a_row, step, record))
        return self.records

    def run_step(self, step: Step) -> dict[str, Any]:
        io, cfg = self.io, self.cfg
        number = step.index + 1
        self._report(number, 'running', step.label)
        io.step_started(step)
        t0_wall = self._wall()
        self._ramp(step.tensions_n)
        if step.prompt:
            self._report(number, 'waiting_operator', step.label, step.prompt)
        io.apply_tip_force(step)
        io.set_tensions(step.tensions_n)  # again: the operator may have taken a while
        start = io.now()
        detector = SettleDetector(cfg, step.tensions_n, start)
        settled = False
        unsettled_because = ''
        while True:
            snap = io.snapshot()
            detector.add(snap)
            self._track(snap)
            now = snap.time_s
            if detector.settled(now):
                settled = True
                break
            if now - start >= cfg.settle_timeout_s:
                unsettled_because = detector.problem(now)
                break
            io.wait(cfg.poll_period_s)
        # the statistics of the window that was judged (a later snapshot could find it
        # emptied by a late sample); the arrays (backbone, model) from the newest snapshot
        stats = detector.summary(now)
        judged = now
        snap = io.snapshot(full=True)
        record = self._record(step, snap, stats, settled, judged - start, t0_wall)
        record['settle_problem'] = unsettled_because
        self._durations.append(self._wall() - t0_wall)
        io.step_finished(step, record)
        return record

    def _track(self, snap: Snapshot) -> None:
        """Largest excursion of each cable's tension beyond its target, in the direction the
        setpoint moved (an overshoot makes the controller reverse the cable)."""
        for cable, (direction, target) in self._approach.items():
            value = snap.tensions_n.get(cable)
            if value is None or direction == 0:
                continue
            excess = direction * (value - target)
            if excess > self._overshoot.get(cable, 0.0):
                self._overshoot[cable] = excess

    def _ramp(self, target: dict[str, float]) -> None:
        """Move the setpoints from the previous step's to ``target``: at
        ``tension_rate_n_s``, and at ``approach_rate_n_s`` over the last ``approach_band_n``
        so the tension controller arrives from one side without overshooting."""
        io, cfg = self.io, self.cfg
        start = {c: self._setpoints.get(c, 0.0) for c in target}
        self._approach = {c: (float(np.sign(round(target[c] - start[c], 9))), target[c])
                          for c in target}
        self._overshoot = {c: 0.0 for c in target}
        span = max((abs(target[c] - start[c]) for c in target), default=0.0)
        if cfg.tension_rate_n_s <= 0 or span <= 0:
            io.set_tensions(target)
            self._setpoints = dict(target)
            return
        fast = max(span - cfg.approach_band_n, 0.0)
        slow = span - fast
        t_fast = fast / cfg.tension_rate_n_s
        t_slow = slow / cfg.approach_rate_n_s if cfg.approach_rate_n_s > 0 else 0.0
        t0 = io.now()
        while True:
            t = io.now() - t0
            if t < t_fast:
                done = cfg.tension_rate_n_s * t
            elif t < t_fast + t_slow:
                done = fast + cfg.approach_rate_n_s * (t - t_fast)
            else:
                done = span
            k = min(done / span, 1.0)
            io.set_tensions({c: start[c] + k * (target[c] - start[c]) for c in target})
            if k >= 1.0:
                break
            io.wait(cfg.poll_period_s)
            self._track(io.snapshot())
        self._setpoints = dict(target)

    def _record(self, step: Step, snap: Snapshot, stats: dict[str, Any], settled: bool,
                settle_time_s: float, t0_wall: float) -> dict[str, Any]:
        rec: dict[str, Any] = {
            'index': step.index, 'step': step.index + 1, 'label': step.label,
            'protocol': step.protocol, 'cycle': step.cycle, 'direction': step.direction,
            'sliding': step.sliding, 'settled': settled, 'settle_time_s': settle_time_s,
            'start_unix_s': t0_wall, 'end_unix_s': self._wall(),
            'force_x_n': float(step.tip_force_n[0]), 'force_y_n': float(step.tip_force_n[1]),
            'force_z_n': float(step.tip_force_n[2]),
        }
        for cable, target in step.tensions_n.items():
            mean, std = stats.get(cable, (math.nan, math.nan))
            rec[f'setpoint_{cable}_n'] = float(target)
            rec[f'tension_{cable}_n'] = mean
            rec[f'tension_{cable}_std_n'] = std
        rec.update(_xyz('tip', stats['tip']))
        for cable in step.tensions_n:
            rec[f'tension_{cable}_overshoot_n'] = float(self._overshoot.get(cable, 0.0))
        rec['overshoot'] = any(v > self.cfg.overshoot_tolerance_n
                               for v in self._overshoot.values())
        rec['tip_samples'] = stats['tip_samples']
        rec['tension_samples'] = stats['tension_samples']
        rec.update(_xyz('model_tip', snap.model_tip_m))
        if stats['tip'] is not None and snap.model_tip_m is not None:
            rec['tip_error_m'] = float(np.linalg.norm(
                np.asarray(stats['tip']) - np.asarray(snap.model_tip_m)))
        else:
            rec['tip_error_m'] = math.nan
        for name, value in snap.servo_positions_rad.items():
            rec[f'servo_{name}_rad'] = float(value)
        for name, value in snap.cable_displacements_m.items():
            rec[f'displacement_{name}_m'] = float(value)
        rec['backbone_m'] = None if snap.backbone_m is None else np.asarray(snap.backbone_m)
        rec['model_backbone_m'] = None if snap.model_backbone_m is None else \
            np.asarray(snap.model_backbone_m)
        return rec

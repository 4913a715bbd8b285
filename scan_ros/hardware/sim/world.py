"""The simulated rig: one physical world shared by every simulated device.

Each servo turns a spool; the cable it winds is displaced by ``spool_radius * shaft angle``
(minus the configured slack). Servos move toward their goals with a finite speed (a position
loop of bandwidth ``servo_position_gain_per_s`` that saturates at ``servo_max_speed_rad_s``)
and only while their torque is on; with torque off the geared shaft stays where it is.
The cable tensions follow quasi-statically from the displacements, the cables' stiffness and
the manipulator's compliance (:mod:`cable_solver`, on the static model with the world's
*true* parameters, which may differ from the nominal ones used by the nodes).

The world is thread-safe (one lock) and advances with a clock: ``time.monotonic`` by default,
or a :class:`ManualClock` for deterministic tests. Callers that pass ``now_s`` must use the
same clock; time never runs backwards. Servo motion is integrated exactly between calls; the
tensions are re-solved lazily, when a tension or the shape is asked for and the inputs moved.

It implements :class:`ServoPlant` (for the Dynamixel emulator) and :class:`TensionSource`
(for the load-cell display emulator).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from scan_ros import names
from scan_ros.config import ConfigError
from scan_ros.hardware.interfaces import ServoPlant, ServoPlantState, TensionSource
from scan_ros.hardware.sim.cable_solver import CableSolver, SolverStatus
from scan_ros.hardware.sim.config import SimRigConfig, load_sim_config


class ManualClock:
    """A clock that moves only when told: ``clock()`` reads it, ``advance(dt)`` moves it."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt_s: float) -> float:
        if dt_s < 0:
            raise ValueError('ManualClock.advance: dt_s must not be negative')
        with self._lock:
            self._t += dt_s
            return self._t


@dataclass
class _Servo:
    servo_id: int
    cable: str
    position_rad: float
    goal_rad: float
    velocity_rad_s: float = 0.0
    torque_on: bool = False
    speed_limit_rad_s: float = math.inf     # the servo's own limit (Moving Speed register)


def _build_model(cfg: SimRigConfig) -> Any:
    from scan_ros.model import ScanModel, load_parameters  # the world's truth

    params = load_parameters(cfg.model_file) if cfg.model_file else load_parameters()
    changes: dict[str, float] = {}
    if cfg.youngs_modulus_pa > 0.0:
        changes['youngs_modulus_pa'] = cfg.youngs_modulus_pa
    if cfg.friction_coefficient >= 0.0:
        changes['friction_coefficient'] = cfg.friction_coefficient
    if changes:
        params = params.replace(**changes)
    return ScanModel(params)


def _check_config(cfg: SimRigConfig) -> None:
    def pair(name: str, kind: type = float) -> None:
        value = getattr(cfg, name)
        if len(value) != 2 or not all(isinstance(v, kind) for v in value):
            raise ConfigError(f'SimRigConfig.{name}: expected two {kind.__name__}s '
                              f'(cables a and b), got {value!r}')
    pair('servo_ids', int)
    if len(set(cfg.servo_ids)) != 2:
        raise ConfigError(f'SimRigConfig.servo_ids: ids must differ, got {cfg.servo_ids}')
    for name in ('servo_initial_rad', 'cable_slack_m', 'tension_offset_n'):
        pair(name)
    if any(s < 0 for s in cfg.cable_slack_m):
        raise ConfigError('SimRigConfig.cable_slack_m: slack must not be negative')
    if len(cfg.tip_force_n) != 3:
        raise ConfigError(f'SimRigConfig.tip_force_n: expected [fx, fy, fz], '
                          f'got {cfg.tip_force_n!r}')


class SimulatedRig(ServoPlant, TensionSource):
    """Two servos, two cables, two load cells and the manipulator, in one world."""

    def __init__(self, config: SimRigConfig | None = None, model: Any = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.config = cfg = config or SimRigConfig()
        _check_config(cfg)
        self._lock = threading.RLock()
        self._clock = clock or time.monotonic
        self.real_time = clock is None or clock is time.monotonic
        self._wall_offset = time.time() - self._clock()
        self._t = self._clock()
        self.model = model if model is not None else _build_model(cfg)
        self.cables = tuple(names.CABLE_NAMES)
        starts = zip(cfg.servo_ids, self.cables, cfg.servo_initial_rad, strict=True)
        self._servos = {sid: _Servo(sid, cable, float(q0), float(q0))
                        for sid, cable, q0 in starts}
        self._radius = cfg.spool_radius_m
        self._slack = np.asarray(cfg.cable_slack_m, dtype=float)
        self._offset = np.asarray(cfg.tension_offset_n, dtype=float)
        self._solver = CableSolver(self.model, cfg.cable_stiffness_n_per_m,
                                   tolerance_m=cfg.solve_tolerance_m,
                                   resolve_threshold_m=cfg.resolve_threshold_m,
                                   reversal_threshold_m=cfg.reversal_threshold_m,
                                   tip_force_n=tuple(cfg.tip_force_n))
        self._rng = np.random.default_rng(cfg.noise_seed)
        self._unplugged: set[str] = set()
        self._solved_at = -math.inf
        self._tensions = np.zeros(2)
        self._solve()

    # ------------------------------------------------------------------ time
    @property
    def clock(self) -> Callable[[], float]:
        """The world's clock (a :class:`ManualClock` in deterministic tests)."""
        return self._clock

    def now(self) -> float:
        """The world's time on its clock [s]."""
        with self._lock:
            return max(self._t, self._clock())

    def wall_time(self, t_s: float) -> float:
        """``time.time()`` equivalent of world time ``t_s`` (for message stamps)."""
        return t_s + self._wall_offset

    def advance(self, now_s: float | None = None) -> float:
        """Move the servos to ``now_s`` (default: the clock's time); returns the world time."""
        with self._lock:
            now = self._clock() if now_s is None else float(now_s)
            dt = now - self._t
            if dt > 0.0:
                for servo in self._servos.values():
                    self._move(servo, dt)
                self._t = now
            return self._t

    def _move(self, s: _Servo, dt: float) -> None:
        if not s.torque_on:
            s.velocity_rad_s = 0.0
            return
        vmax = min(self.config.servo_max_speed_rad_s, s.speed_limit_rad_s)
        gain = self.config.servo_position_gain_per_s
        error = s.goal_rad - s.position_rad
        band = vmax / gain  # beyond this error the speed saturates
        if abs(error) > band:
            sign = math.copysign(1.0, error)
            t_sat = (abs(error) - band) / vmax
            if dt <= t_sat:
                s.position_rad += sign * vmax * dt
                s.velocity_rad_s = sign * vmax
                return
            dt -= t_sat
            error = sign * band
        error *= math.exp(-gain * dt)
        s.position_rad = s.goal_rad - error
        s.velocity_rad_s = gain * error

    # ------------------------------------------------------------------ servos
    @property
    def servo_ids(self) -> list[int]:
        return list(self._servos)

    def _servo(self, servo_id: int) -> _Servo:
        try:
            return self._servos[servo_id]
        except KeyError:
            raise KeyError(f'simulated rig has no servo {servo_id} '
                           f'(servos: {", ".join(map(str, self._servos))})') from None

    def cable_of(self, servo_id: int) -> str:
        return self._servo(servo_id).cable

    def set_goal_rad(self, servo_id: int, goal_rad: float, now_s: float | None = None) -> None:
        if not math.isfinite(goal_rad):
            raise ValueError(f'servo {servo_id}: goal must be finite, got {goal_rad}')
        with self._lock:
            servo = self._servo(servo_id)
            self.advance(now_s)
            servo.goal_rad = float(goal_rad)

    def set_torque(self, servo_id: int, enabled: bool, now_s: float | None = None) -> None:
        with self._lock:
            servo = self._servo(servo_id)
            self.advance(now_s)
            if enabled and not servo.torque_on:
                servo.goal_rad = servo.position_rad  # like a Dynamixel: hold where it is
            servo.torque_on = bool(enabled)

    def set_speed_limit(self, servo_id: int, speed_rad_s: float | None,
                        now_s: float | None = None) -> None:
        """The servo's own speed limit (None: its top speed, ``servo_max_speed_rad_s``)."""
        with self._lock:
            servo = self._servo(servo_id)
            self.advance(now_s)
            servo.speed_limit_rad_s = math.inf if speed_rad_s is None else float(speed_rad_s)

    def servo_state(self, servo_id: int, now_s: float | None = None) -> ServoPlantState:
        with self._lock:
            servo = self._servo(servo_id)
            self._current(now_s, max_age_s=0.1)  # the load needs a tension, not a fresh one
            tension = self._tensions[self.cables.index(servo.cable)]
            load = tension * self._radius / self.config.servo_stall_torque_nm
            return ServoPlantState(position_rad=servo.position_rad,
                                   velocity_rad_s=servo.velocity_rad_s,
                                   load_fraction=float(load) if servo.torque_on else 0.0,
                                   temperature_c=self.config.temperature_c,
                                   voltage_v=self.config.supply_voltage_v)

    def torque_enabled(self, servo_id: int) -> bool:
        with self._lock:
            return self._servo(servo_id).torque_on

    def goal_rad(self, servo_id: int) -> float:
        with self._lock:
            return self._servo(servo_id).goal_rad

    def update(self, servo_id: int, goal_rad: float, torque_on: bool,
               now_s: float) -> ServoPlantState:
        """ServoPlant: advance to ``now_s`` with the old goal, then take the new one."""
        with self._lock:
            state = self.servo_state(servo_id, now_s)
            servo = self._servo(servo_id)
            if torque_on and not servo.torque_on:
                servo.goal_rad = servo.position_rad
            servo.torque_on = bool(torque_on)
            if torque_on and math.isfinite(goal_rad):
                servo.goal_rad = float(goal_rad)
            return state

    # ------------------------------------------------------------------ cables
    def displacements_m(self, now_s: float | None = None) -> np.ndarray:
        """(2,) cable pulled in beyond the slack, cables a and b [m] (negative = slack)."""
        with self._lock:
            self.advance(now_s)
            angles = np.array([s.position_rad for s in self._servos.values()])
            return angles * self._radius - self._slack

    def _solve(self) -> None:
        x = self.displacements_m()
        self._tensions = self._solver.solve(x)
        self._solved_at = self._t

    def _current(self, now_s: float | None, max_age_s: float = 0.0) -> None:
        self.advance(now_s)
        if self._t - self._solved_at > max_age_s:
            self._solve()

    def _index(self, channel: str) -> int:
        try:
            return self.cables.index(channel)
        except ValueError:
            raise KeyError(f'simulated rig has no cable {channel!r} '
                           f'(cables: {", ".join(self.cables)})') from None

    def tension_n(self, channel: str, now_s: float | None = None) -> float:
        """TensionSource: the true tension of ``channel`` [N], no noise."""
        with self._lock:
            j = self._index(channel)
            self._current(now_s)
            return float(self._tensions[j])

    def tensions_n(self, now_s: float | None = None) -> dict[str, float]:
        with self._lock:
            self._current(now_s)
            return {c: float(t) for c, t in zip(self.cables, self._tensions, strict=True)}

    def measured_tension_n(self, channel: str, now_s: float | None = None) -> float:
        """What the load cell reads: truth + zero offset + Gaussian noise [N]."""
        with self._lock:
            j = self._index(channel)
            true = self.tension_n(channel, now_s)
            noise = self._rng.normal(0.0, self.config.tension_noise_n) \
                if self.config.tension_noise_n > 0 else 0.0
            return float(true + self._offset[j] + noise)

    def sample_load_cells(self, channels: list[str], at_s: float
                          ) -> tuple[float, dict[str, float]]:
        """What the load cells of ``channels`` read when sampled at ``at_s``, and the world
        time those values belong to: ``at_s``, or later when the world has already moved
        past it (time never runs backwards, so a sample taken late, by a thread that woke
        late, is of the present world, and must be stamped so)."""
        with self._lock:
            values = {c: self.measured_tension_n(c, at_s) for c in channels}
            return max(self._t, float(at_s)), values

    def shape(self, now_s: float | None = None) -> Any:
        """The latest solved Shape (the camera's and the tests' truth)."""
        with self._lock:
            self._current(now_s)
            return self._solver.shape

    def set_tip_force(self, force_n: Any, moment_nm: float = 0.0,
                      now_s: float | None = None) -> None:
        """The external load on the tip (the bench's XYZ stage), in scan_base [N, N·m]."""
        with self._lock:
            self.advance(now_s)
            self._solver.set_tip_load(force_n, moment_nm)
            self._solved_at = -math.inf

    @property
    def tip_force_n(self) -> np.ndarray:
        with self._lock:
            return self._solver.tip_force.copy()

    @property
    def solver_status(self) -> SolverStatus:
        """Counters and the last model failure (the world keeps running through failures)."""
        with self._lock:
            return SolverStatus(**vars(self._solver.status))

    # ------------------------------------------------------------------ devices
    def unplug(self, device: str) -> None:
        """Simulate a lost device: ``'servos'`` or a cable name (its load cell)."""
        with self._lock:
            self._unplugged.add(device)

    def replug(self, device: str) -> None:
        with self._lock:
            self._unplugged.discard(device)

    def plugged(self, device: str) -> bool:
        with self._lock:
            return device not in self._unplugged


_shared: SimulatedRig | None = None
_shared_lock = threading.Lock()


def shared_rig(config: SimRigConfig | None = None) -> SimulatedRig:
    """The process's one simulated rig, created on first use (config/sim_rig.yaml's ``sim``)."""
    global _shared
    with _shared_lock:
        if _shared is None:
            _shared = SimulatedRig(config or load_sim_config())
        return _shared


def set_shared_rig(rig: SimulatedRig | None) -> None:
    """Install ``rig`` as the process's rig (tests), or drop it with None."""
    global _shared
    with _shared_lock:
        _shared = rig

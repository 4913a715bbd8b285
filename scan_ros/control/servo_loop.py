"""The servo node's cycle without ROS: commands, tension control, safety, reconnects.

One :class:`ServoLoop` owns a :class:`ServoBus`. Its :meth:`~ServoLoop.cycle` runs on the
node's bus thread: read every servo, apply the safety rules, write the goals. Commands,
tension samples and service requests arrive from other threads through thread-safe methods.

Safety rules (each one is a test in test/test_servo_safety.py):

* goals are clamped to ``[position_min_rad, position_max_rad]``;
* a tension above ``tension_limit_n``, or a reading that is not a finite number (a display
  overload reads inf), drops that cable's goal and setpoint and backs the servo off to
  ``safe_position_rad``; it takes new commands again once it is there and a finite tension
  below the limit is read (:func:`~.safety_rules.over_ceiling`);
* without a tension sample for ``tension_timeout_s`` a cable is never pulled further: its
  goal is held where the servo was when the tension went stale, and every release lowers
  that limit for good until a fresh tension arrives (:func:`~.safety_rules.blind_pull_limit`);
  reported at ERROR if the cable was loaded, WARN otherwise;
* a servo reporting overload or overheating (P2 also electrical shock or encoder error) is
  latched as faulted: no goals, commands refused, until ``clear_error`` recovers it;
* a lost port (or ``max_consecutive_errors`` failed cycles) drops every goal and setpoint;
  the loop reconnects with exponential back-off and, once the servos answer, holds them at
  the positions it has just read;
* at every connect the servos' own speed limit is set to ``speed_limit_rad_s`` (Moving Speed
  on Protocol 1.0, Profile Velocity on 2.0), so however late a cycle comes, a servo moves at
  most that fast toward the last goal it was sent. A cycle that starts more than
  ``late_cycle_factor`` periods after the previous one is late: counted and reported, with
  the cycle-time percentiles, in the bus diagnostics;
* a servo that reports its bus watchdog stopped it (Protocol 2.0: no packet for longer than
  ``bus_watchdog_s``, the PC stalled) was re-armed by the bus holding where it stopped; the
  loop counts it and restarts that cable's tension controller from the measured position.
"""

from __future__ import annotations

import inspect
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from scan_ros import names
from scan_ros.config import ConfigError, setting
from scan_ros.control.cycle_stats import CycleStats
from scan_ros.control.safety_rules import blind_pull_limit, over_ceiling
from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.interfaces import DeviceError, PortLostError, ServoBus, ServoState

# Hardware-error words (as ServoState.errors spells them) that shut a servo down.
FAULT_WORDS = frozenset(
    [*ct.PROTOCOL1.hardware_error_words(ct.PROTOCOL1.fault_mask),
     *ct.PROTOCOL2.hardware_error_words(ct.PROTOCOL2.fault_mask)])

HOLD, POSITION, TENSION, RELEASE = 'hold', 'position', 'tension', 'release'
WATCHDOG_MIN_CYCLES = 4     # the bus watchdog must outlast this many cycle periods
WATCHDOG_LOG_PERIOD_S = 10.0  # a busy PC may trip it often: one log line per this at most
TORQUE_ATTEMPTS = 3          # per servo, a torque write (safe stop, torque service)
TORQUE_RETRY_S = 0.02        # between two attempts (a late reply clears meanwhile)
LATE_WARN_FRACTION = 0.01   # the bus status is WARN while more recent cycles than this are late
OK, WARN, ERROR = 'OK', 'WARN', 'ERROR'


def _first_port_lost(errors: list[DeviceError]) -> DeviceError:
    """The error to raise for failed torque writes: a lost port first (the loop reconnects)."""
    return next((e for e in errors if isinstance(e, PortLostError)), errors[0])


@dataclass
class ServoLoopConfig:
    """What servo_node does with the bus (every field is a servo_node parameter)."""

    cable_names: list = setting(list(names.CABLE_NAMES), 'cable pulled by each servo, in the '
                                'order of servo_ids', read_only=True)
    rate_hz: float = setting(200.0, 'bus cycles per second (one goal write + one state read)',
                             low=1.0, high=1000.0)
    state_rate_hz: float = setting(50.0, 'servo/joint_states and cable/displacement are '
                                   'published at most this often (at most once per bus '
                                   'cycle; the tension control runs every cycle whatever '
                                   'this is) [Hz]', low=0.1, high=1000.0)
    spool_radius_m: float = setting(0.01, 'radius of the spool the cable winds on [m]: cable '
                                    'displacement = radius x shaft angle', low=0.001, high=0.1)
    position_min_rad: float = setting(-0.5, 'software limit: lowest goal shaft angle [rad]',
                                      low=-3.1, high=3.1)
    position_max_rad: float = setting(1.5, 'software limit: highest goal shaft angle [rad]',
                                      low=-3.1, high=3.1)
    safe_position_rad: float = setting(0.0, 'shaft angle the servos back off to on release or '
                                       'over-tension (cable slack) [rad]', low=-3.1, high=3.1)
    position_tolerance_rad: float = setting(0.02, 'a servo this close to the safe position has '
                                            'arrived there [rad]', low=0.001, high=0.5)
    tension_limit_n: float = setting(10.0, 'tension ceiling [N]: above it (or on a reading '
                                     'that is not a finite number: display overload) the '
                                     'servo stops pulling and backs off to the safe position',
                                     low=0.1, high=50.0)
    tension_timeout_s: float = setting(0.25, 'a tension older than this is unknown: the cable is '
                                       'held, never pulled further, and each release lowers '
                                       'the hold for good [s]', low=0.01, high=10.0)
    loaded_tension_n: float = setting(0.2, 'a cable whose last tension was above this counts as '
                                      'loaded (stale tension is then an ERROR) [N]',
                                      low=0.0, high=10.0)
    require_tension: bool = setting(True, 'refuse to pull a cable without a fresh tension; '
                                    'false only to commission servos with no load cells',
                                    read_only=True)
    torque_on_start: bool = setting(False, 'enable torque (holding the present position) once '
                                    'the bus is connected', read_only=True)
    stall_torque_nm: float = setting(ct.STALL_TORQUE_NM, 'torque at load fraction 1, for the '
                                     'effort of servo/joint_states [N m]', low=0.1, high=20.0)
    temperature_warn_c: float = setting(65.0, 'WARN above this servo temperature [degC]',
                                        low=20.0, high=100.0)
    speed_limit_rad_s: float = setting(1.5, "the servos' own speed limit, written at every "
                                       'connect (P1 Moving Speed, P2 Profile Velocity): the '
                                       'fastest a servo moves toward its last goal, however '
                                       'late the next cycle; 0 = the servo maximum [rad/s]',
                                       low=0.0, high=12.0)
    late_cycle_factor: float = setting(2.0, 'a cycle that starts more than this many periods '
                                       '(1/rate_hz) after the previous one is late: counted '
                                       'and reported', low=1.1, high=100.0)
    max_consecutive_errors: int = setting(5, 'failed cycles in a row that count as a lost bus',
                                          low=1, high=1000)
    reconnect_min_s: float = setting(0.1, 'first reconnect attempt after this [s]',
                                     low=0.01, high=10.0)
    reconnect_max_s: float = setting(2.0, 'reconnect back-off doubles up to this [s]',
                                     low=0.05, high=60.0)
    diagnostics_period_s: float = setting(1.0, 'period of /diagnostics [s]', low=0.1, high=10.0,
                                          read_only=True)

    def check(self) -> None:
        if self.position_min_rad >= self.position_max_rad:
            raise ConfigError(f'position_min_rad ({self.position_min_rad}) must be below '
                              f'position_max_rad ({self.position_max_rad})')
        if not self.position_min_rad <= self.safe_position_rad <= self.position_max_rad:
            raise ConfigError(f'safe_position_rad ({self.safe_position_rad}) must lie within '
                              'the position limits')
        if self.reconnect_min_s > self.reconnect_max_s:
            raise ConfigError('reconnect_min_s must not exceed reconnect_max_s')


@dataclass
class ServoNodeConfig(ServoLoopConfig, DynamixelConfig):
    """All parameters of servo_node: the bus, then what the node does with it."""

    backend: str = setting('dynamixel', 'servo bus: dynamixel (real servos, or the emulator on '
                           'a pty) or sim (the simulated rig, in-process)',
                           choices=('dynamixel', 'sim'), read_only=True)

    def check(self) -> None:
        DynamixelConfig.check(self)
        ServoLoopConfig.check(self)
        if len(self.cable_names) != len(self.servo_ids):
            raise ConfigError(f'cable_names: needs {len(self.servo_ids)} entries (one per '
                              f'servo), got {len(self.cable_names)}')
        cycles = WATCHDOG_MIN_CYCLES / self.rate_hz
        if self.protocol == 2.0 and 0.0 < self.bus_watchdog_s < cycles:
            raise ConfigError(f'bus_watchdog_s: {self.bus_watchdog_s:g} s is less than '
                              f'{WATCHDOG_MIN_CYCLES} cycles at rate_hz {self.rate_hz:g} '
                              f'({cycles:g} s): the servos would stop between cycles')


@dataclass(eq=False)
class Channel:
    """One servo and the cable it pulls."""

    name: str
    cable: str
    servo_id: int
    mode: str = HOLD
    goal_rad: float = 0.0
    command_rad: float = 0.0
    setpoint_n: float | None = None
    controller: object | None = None
    controller_takes_age: bool = False  # update(..., tension_age_s=) is accepted
    controller_fresh: bool = False      # reset() called since the tension came back
    fault: list[str] = field(default_factory=list)
    tripped: bool = False
    hold_limit_rad: float | None = None
    tension_n: float | None = None
    tension_peak_n: float = 0.0       # highest reading since the start (inf: not finite)
    trips: int = 0                    # times over the ceiling
    tension_at: float | None = None
    state: ServoState | None = None
    clamped: int = 0


@dataclass
class Sample:
    """What one cycle measured, for publishing."""

    names: list[str]
    cables: list[str]
    position_rad: list[float]
    velocity_rad_s: list[float]
    effort_nm: list[float]
    cable_m: list[float]
    cable_m_s: list[float]


@dataclass
class _Request:
    action: str
    arg: object
    done: threading.Event = field(default_factory=threading.Event)
    result: tuple[bool, str] = (False, 'not processed')


class ServoLoop:
    """Commands in, goals out, safety in between (see the module docstring)."""

    def __init__(self, bus: ServoBus, config: ServoNodeConfig | ServoLoopConfig,
                 servo_names: list[str], cable_names: list[str],
                 controller_factory: Callable[[], object] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 log: logging.Logger | None = None) -> None:
        self.bus, self.config, self.clock = bus, config, clock
        self.log = log or logging.getLogger(__name__)
        self.controller_factory = controller_factory
        self.channels = [Channel(n, c, i) for n, c, i
                         in zip(servo_names, cable_names, bus.servo_ids, strict=True)]
        self._by_name = {c.name: c for c in self.channels}
        self._by_cable = {c.cable: c for c in self.channels}
        self._lock = threading.Lock()
        self._requests: queue.SimpleQueue[_Request] = queue.SimpleQueue()
        self.connected = False
        self.ever_connected = False
        self.last_error = ''
        self.comm_errors = 0
        self.reconnects = 0
        self.connect_attempts = 0
        self.cycles = 0
        self.loop_hz = 0.0
        self._consecutive = 0
        self._backoff = config.reconnect_min_s
        self._next_attempt = 0.0
        self._last_cycle: float | None = None
        self._cycled_at: float | None = None    # start of the last connected cycle
        self.cycle_stats = CycleStats(1.0 / config.rate_hz, config.late_cycle_factor)
        # How old the tension readings are (a CycleStats as a window of durations: only its
        # percentiles are reported): on arrival (the sample's stamp to tension_measured) and
        # as the tension controller uses them, every cycle (arrival plus the wait for the
        # next reading). The overshoot bound allows a cable the less lead the older they are.
        self.tension_arrival_ages = CycleStats(1.0 / config.rate_hz)
        self.tension_use_ages = CycleStats(1.0 / config.rate_hz)
        self.watchdog_trips = 0
        self._watchdog_said_at = -math.inf
        self._torque_off_done = False           # safe_stop() succeeded
        self.running = False      # set by whoever calls cycle() repeatedly

    # -- inputs (any thread) -------------------------------------------------------------------

    def tension_measured(self, tensions_n: dict[str, float], age_s: float = 0.0) -> None:
        """Tensions by cable name, measured ``age_s`` ago (from the message stamp), so a
        sample that arrives late is not taken for a fresh one. Older than the sample
        already held: ignored."""
        measured_at = self.clock() - max(0.0, age_s)
        if tensions_n and math.isfinite(age_s):
            self.tension_arrival_ages.add(max(0.0, age_s))
        with self._lock:
            for cable, value in tensions_n.items():
                ch = self._by_cable.get(cable)
                if ch is None:
                    continue
                if ch.tension_at is None or measured_at >= ch.tension_at:
                    # kept even when not finite: an overload is over the ceiling
                    value = float(value)
                    ch.tension_n, ch.tension_at = value, measured_at
                    peak = value if math.isfinite(value) else math.inf
                    ch.tension_peak_n = max(ch.tension_peak_n, peak)

    def command_positions(self, goals_rad: dict[str, float]) -> list[str]:
        """Shaft-angle goals by servo name; returns why any of them was refused."""
        return self._command({self._by_name.get(k, k): v for k, v in goals_rad.items()},
                             POSITION, 1.0, 'rad')

    def command_cables(self, goals_m: dict[str, float]) -> list[str]:
        """Cable-displacement goals by cable name [m]."""
        return self._command({self._by_cable.get(k, k): v for k, v in goals_m.items()},
                             POSITION, 1.0 / self.config.spool_radius_m, 'm')

    def command_tensions(self, setpoints_n: dict[str, float]) -> list[str]:
        """Tension setpoints by cable name [N]; the controller then moves the servo."""
        refused = []
        with self._lock:
            for ch, value in ((self._by_cable.get(k, k), v) for k, v in setpoints_n.items()):
                problem = self._refusal(ch, value)
                if problem is None and not 0.0 <= value < self.config.tension_limit_n:
                    problem = (f'setpoint {value:g} N is outside 0 .. '
                               f'{self.config.tension_limit_n:g} N')
                if problem is None and self.controller_factory is None:
                    problem = 'no tension controller available'
                if problem:
                    refused.append(f'{getattr(ch, "cable", ch)}: {problem}')
                    continue
                if ch.controller is None:
                    ch.controller = self.controller_factory()
                    ch.controller_takes_age = 'tension_age_s' in \
                        inspect.signature(ch.controller.update).parameters
                if ch.mode != TENSION:
                    ch.controller_fresh = False
                ch.mode, ch.setpoint_n = TENSION, value
        return refused

    def request(self, action: str, arg: object = None, timeout_s: float = 3.0
                ) -> tuple[bool, str]:
        """Run a service action on the bus thread: enable_torque (arg bool), stop, release,
        clear_error. Returns (success, message)."""
        if not self.running:
            return False, 'servo loop is not running'
        req = _Request(action, arg)
        self._requests.put(req)
        if not req.done.wait(timeout_s):
            return False, f'{action}: no answer from the bus thread within {timeout_s:g} s'
        return req.result

    # -- the cycle (bus thread) -------------------------------------------------------------------

    def connect(self) -> bool:
        """Open the bus, read every servo, hold them where they are."""
        now = self.clock()
        self.connect_attempts += 1
        try:
            self.bus.open()
            self.bus.set_speed_limit(self.config.speed_limit_rad_s)
            states = self.bus.read_states()
        except DeviceError as exc:
            self.bus.close()
            if str(exc) != self.last_error:     # say it once, not at every retry
                self.log.error('servo bus: %s; retrying every %.1f s at most', exc,
                               self.config.reconnect_max_s)
            self._schedule_retry(now, str(exc))
            return False
        with self._lock:
            for ch in self.channels:
                self._reset_channel(ch, states[ch.servo_id])
        self.connected, self._consecutive = True, 0
        self._backoff = self.config.reconnect_min_s
        if self.ever_connected:
            self.reconnects += 1
            self.log.warning('servo bus reconnected; holding the servos where they are')
        self.ever_connected = True
        self.last_error = ''
        if self.config.torque_on_start and self.reconnects == 0:
            ok, message = self._enable_torque(True, states)
            if not ok:
                self.log.error(message)
        return True

    def cycle(self) -> Sample | None:
        """One bus cycle; None while disconnected or when the read failed."""
        now = self.clock()
        if self._last_cycle is not None and now > self._last_cycle:
            hz = 1.0 / (now - self._last_cycle)
            self.loop_hz = hz if self.loop_hz == 0.0 else 0.9 * self.loop_hz + 0.1 * hz
        dt = 0.0 if self._last_cycle is None else now - self._last_cycle
        self._last_cycle = now
        if not self.connected:
            self._cycled_at = None
            self._fail_requests(f'servo bus disconnected: {self.last_error}')
            if now >= self._next_attempt:
                self.connect()
            return None
        if self._cycled_at is not None and now > self._cycled_at:
            stats = self.cycle_stats
            stats.nominal_s = 1.0 / self.config.rate_hz     # rate_hz may change at run time
            stats.late_factor = self.config.late_cycle_factor
            stats.add(now - self._cycled_at)
        self._cycled_at = now
        try:
            states = self.bus.read_states()
            self._serve_requests(states)
            with self._lock:
                goals = {ch.servo_id: goal for ch in self.channels
                         if (goal := self._update(ch, states[ch.servo_id], now, dt)) is not None}
            self.bus.write_goal_positions(goals)
        except PortLostError as exc:
            self._lost(now, str(exc))
            return None
        except DeviceError as exc:
            self.comm_errors += 1
            self._consecutive += 1
            self.last_error = str(exc)
            if self._consecutive >= self.config.max_consecutive_errors:
                self._lost(now, f'{self._consecutive} failed cycles in a row: {exc}')
            return None
        self._consecutive = 0
        self.cycles += 1
        return self._sample(states)

    def safe_stop(self) -> str | None:
        """Torque off on every servo, straight on the bus; close it. Returns a problem.

        Once torque went off, a second call (the node's shutdown after a crash already
        stopped the bus) does nothing and reports nothing."""
        if self._torque_off_done:
            return None
        problem = None
        try:
            if getattr(self.bus, 'is_open', True):
                failed = [f'torque off failed: {exc}' for exc in self._set_torque_each(False)]
                self._torque_off_done = not failed
                problem = '; '.join(failed) or None
            elif self.ever_connected:
                problem = 'torque off not possible: the bus is disconnected'
        finally:
            self.bus.close()
            self.connected = False
        return problem

    def _set_torque_each(self, enabled: bool) -> list[DeviceError]:
        """Switch torque servo by servo, each tried up to TORQUE_ATTEMPTS times (a lost
        status packet must neither leave a servo pulling nor keep the next one from being
        switched); the errors of the servos still not confirmed."""
        failed = []
        for dxl_id in self.bus.servo_ids:
            for attempt in range(TORQUE_ATTEMPTS):
                try:
                    self.bus.set_torque(enabled, [dxl_id])
                    break
                except DeviceError as exc:
                    if attempt == TORQUE_ATTEMPTS - 1 or isinstance(exc, PortLostError):
                        failed.append(exc)
                        break
                    time.sleep(TORQUE_RETRY_S)
        return failed

    # -- internals -----------------------------------------------------------------------------

    def _command(self, goals: dict, mode: str, scale: float, unit: str) -> list[str]:
        refused = []
        cfg = self.config
        with self._lock:
            for ch, value in goals.items():
                label = getattr(ch, 'name', ch)
                problem = self._refusal(ch, value)
                if problem:
                    refused.append(f'{label}: {problem}')
                    continue
                goal = value * scale
                clamped = min(cfg.position_max_rad, max(cfg.position_min_rad, goal))
                if clamped != goal:
                    ch.clamped += 1
                    refused.append(f'{label}: goal {value:g} {unit} clamped to the limit '
                                   f'{clamped / scale:g} {unit}')
                ch.mode, ch.command_rad, ch.setpoint_n = mode, clamped, None
        return refused

    def _refusal(self, ch, value: float) -> str | None:
        if not isinstance(ch, Channel):
            return f'unknown name (known: {", ".join(c.name for c in self.channels)}, ' \
                   f'{", ".join(c.cable for c in self.channels)})'
        if not math.isfinite(value):
            return f'{value} is not a number'
        if not self.connected:
            return f'bus disconnected ({self.last_error})'
        if ch.fault:
            return f'servo fault ({", ".join(ch.fault)}): call servo/clear_error'
        if ch.tripped:
            return 'over the tension limit, backing off'
        if not self._torque_on(ch):
            return 'torque is off (call servo/enable_torque first)'
        return None

    @staticmethod
    def _torque_on(ch: Channel) -> bool:
        return ch.state is not None and ch.state.torque_enabled

    def _fresh(self, ch: Channel, now: float) -> bool:
        return ch.tension_at is not None and now - ch.tension_at <= self.config.tension_timeout_s

    def loaded(self, ch: Channel) -> bool:
        """Loaded: last tension above loaded_tension_n, or never measured and pulled in."""
        if ch.tension_n is None:
            return ch.state is not None and \
                ch.state.position_rad > self.config.safe_position_rad + \
                self.config.position_tolerance_rad
        return not ch.tension_n <= self.config.loaded_tension_n   # NaN: loaded

    def _reset_channel(self, ch: Channel, state: ServoState) -> None:
        ch.state = state
        ch.mode = RELEASE if ch.tripped else HOLD     # an over-tension trip still backs off
        ch.setpoint_n, ch.hold_limit_rad = None, None
        ch.goal_rad = ch.command_rad = state.position_rad
        ch.controller_fresh = False

    def _update(self, ch: Channel, st: ServoState, now: float, dt: float) -> float | None:
        """The goal to write for one servo this cycle (None: write nothing)."""
        cfg = self.config
        ch.state = st
        pos = st.position_rad
        if st.watchdog_tripped:
            self.watchdog_trips += 1
            ch.controller_fresh = False     # it stood still: restart from where it is
            if now - self._watchdog_said_at >= WATCHDOG_LOG_PERIOD_S:
                self._watchdog_said_at = now
                self.log.warning('%s (id %d): its bus watchdog stopped it (no packet in time: '
                                 'this PC stalled); re-armed, going on from where it stopped '
                                 '(%d times so far)', ch.name, ch.servo_id, self.watchdog_trips)
        faults = [w for w in st.errors if w in FAULT_WORDS]
        if faults and not ch.fault:
            ch.fault = faults
            self.log.error('%s (id %d): %s; commands refused until servo/clear_error',
                           ch.name, ch.servo_id, ', '.join(faults))
        if ch.fault or not st.torque_enabled:
            if ch.mode != HOLD:
                ch.mode, ch.setpoint_n = HOLD, None
            ch.goal_rad = pos
            return None
        fresh = self._fresh(ch, now)
        over = fresh and over_ceiling(ch.tension_n, cfg.tension_limit_n)
        if over and not ch.tripped:
            ch.tripped = True
            ch.trips += 1
            ch.mode, ch.setpoint_n = RELEASE, None
            self.log.error('%s: tension %.2f N over the %.2f N limit; backing off to %.3f rad',
                           ch.cable, ch.tension_n, cfg.tension_limit_n, cfg.safe_position_rad)
        if ch.tripped and fresh and not over and \
                abs(pos - cfg.safe_position_rad) <= cfg.position_tolerance_rad:
            ch.tripped = False
            ch.mode, ch.goal_rad = HOLD, cfg.safe_position_rad
            self.log.warning('%s: back at the safe position under the limit; commands accepted',
                             ch.cable)
        target = ch.goal_rad
        if ch.mode == POSITION:
            target = ch.command_rad
        elif ch.mode == RELEASE:
            target = cfg.safe_position_rad
        elif ch.mode == TENSION and fresh:
            radius = cfg.spool_radius_m
            if not ch.controller_fresh:
                ch.controller.reset(pos * radius)
                ch.controller_fresh = True
            # the reading may be newer than this cycle's clock sample: age >= 0
            age = max(0.0, now - ch.tension_at)
            self.tension_use_ages.add(age)
            extra = {'tension_age_s': age} if ch.controller_takes_age else {}
            target = ch.controller.update(ch.setpoint_n, ch.tension_n, pos * radius, dt,
                                          **extra) / radius
        elif ch.mode == TENSION:
            ch.controller_fresh = False       # hold until the tension is back, then restart
        if cfg.require_tension and not fresh:
            if ch.hold_limit_rad is None:
                level = 'loaded' if self.loaded(ch) else 'unloaded'
                self.log.warning('%s: no fresh tension (%s cable): holding, not pulling',
                                 ch.cable, level)
            ch.hold_limit_rad = blind_pull_limit(ch.hold_limit_rad, pos, ch.goal_rad)
            target = min(target, ch.hold_limit_rad)
        else:
            ch.hold_limit_rad = None
        ch.goal_rad = min(cfg.position_max_rad, max(cfg.position_min_rad, target))
        return ch.goal_rad

    def _sample(self, states: dict[int, ServoState]) -> Sample:
        r, torque = self.config.spool_radius_m, self.config.stall_torque_nm
        sts = [states[ch.servo_id] for ch in self.channels]
        return Sample(names=[c.name for c in self.channels],
                      cables=[c.cable for c in self.channels],
                      position_rad=[s.position_rad for s in sts],
                      velocity_rad_s=[s.velocity_rad_s for s in sts],
                      effort_nm=[s.load_fraction * torque for s in sts],
                      cable_m=[s.position_rad * r for s in sts],
                      cable_m_s=[s.velocity_rad_s * r for s in sts])

    def _lost(self, now: float, message: str) -> None:
        self.connected = False
        self.bus.close()
        with self._lock:
            for ch in self.channels:
                ch.mode, ch.setpoint_n, ch.hold_limit_rad = HOLD, None, None
        self.log.error('servo bus lost: %s; goals dropped, reconnecting', message)
        self._backoff = self.config.reconnect_min_s
        self._schedule_retry(now, message)

    def _schedule_retry(self, now: float, message: str) -> None:
        self.last_error = message
        self._next_attempt = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.config.reconnect_max_s)

    def _fail_requests(self, message: str) -> None:
        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                return
            req.result = (False, message)
            req.done.set()

    def _serve_requests(self, states: dict[int, ServoState]) -> None:
        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                return
            with self._lock:
                for ch in self.channels:
                    ch.state = states[ch.servo_id]
            try:
                req.result = self._serve(req, states)
            except PortLostError:
                req.result = (False, 'servo bus lost during the request')
                req.done.set()
                raise
            except DeviceError as exc:
                req.result = (False, str(exc))
            req.done.set()

    def _serve(self, req: _Request, states: dict[int, ServoState]) -> tuple[bool, str]:
        if req.action == 'enable_torque':
            return self._enable_torque(bool(req.arg), states)
        if req.action == 'stop':
            with self._lock:
                for ch in self.channels:
                    ch.mode, ch.setpoint_n = HOLD, None
                    ch.goal_rad = ch.state.position_rad
            return True, 'holding the present positions; goals and setpoints dropped'
        if req.action == 'release':
            with self._lock:
                movable = [ch for ch in self.channels if not ch.fault]
                for ch in movable:
                    ch.mode, ch.setpoint_n = RELEASE, None
            skipped = [ch.name for ch in self.channels if ch.fault]
            return True, ('backing off to the safe position'
                          + (f' (faulted, not moved: {", ".join(skipped)})' if skipped else ''))
        if req.action == 'clear_error':
            return self._clear_errors(states)
        return False, f'unknown action {req.action!r}'

    def _enable_torque(self, enable: bool, states: dict[int, ServoState]) -> tuple[bool, str]:
        if not enable:
            failed = self._set_torque_each(False)
            with self._lock:
                for ch in self.channels:
                    ch.mode, ch.setpoint_n = HOLD, None
                    ch.goal_rad = states[ch.servo_id].position_rad
                    states[ch.servo_id].torque_enabled = False
            if failed:
                raise _first_port_lost(failed)
            return True, 'torque off'
        faulted = [f'{ch.name} ({", ".join(ch.fault)})' for ch in self.channels if ch.fault]
        if faulted:
            return False, f'faulted, call servo/clear_error first: {"; ".join(faulted)}'
        with self._lock:
            goals = {}
            for ch in self.channels:
                ch.mode, ch.setpoint_n, ch.hold_limit_rad = HOLD, None, None
                ch.goal_rad = min(self.config.position_max_rad,
                                  max(self.config.position_min_rad,
                                      states[ch.servo_id].position_rad))
                goals[ch.servo_id] = states[ch.servo_id].position_rad
        self.bus.write_goal_positions(goals)   # hold where they are, then enable
        failed = self._set_torque_each(True)
        if failed:                             # never half on: every servo off again
            undone = self._set_torque_each(False)
            lost = _first_port_lost(failed + undone)
            if isinstance(lost, PortLostError):
                raise lost
            raise DeviceError(f'{failed[0]}; torque off again'
                              + (f' (failed: {undone[0]})' if undone else ''))
        for st in states.values():
            st.torque_enabled = True
        return True, 'torque on, holding the present positions'

    def _clear_errors(self, states: dict[int, ServoState]) -> tuple[bool, str]:
        faulted = [ch for ch in self.channels if ch.fault]
        if not faulted:
            return True, 'no servo fault to clear'
        for ch in faulted:
            self.bus.clear_error(ch.servo_id)
        states.update(self.bus.read_states())   # the rest of this cycle uses these
        still = []
        with self._lock:
            for ch in faulted:
                st = states[ch.servo_id]
                faults = [w for w in st.errors if w in FAULT_WORDS]
                if faults:
                    ch.fault = faults
                    still.append(f'{ch.name}: {", ".join(faults)}')
                else:
                    ch.fault = []
                    self._reset_channel(ch, st)
        if still:
            return False, f'still faulted: {"; ".join(still)}'
        return True, f'cleared {", ".join(ch.name for ch in faulted)}; holding'

    # -- diagnostics -----------------------------------------------------------------------------

    def servo_report(self, ch: Channel, now: float | None = None
                     ) -> tuple[str, str, dict[str, object]]:
        """(level, message, values) for one servo."""
        now = self.clock() if now is None else now
        cfg, st = self.config, ch.state
        fresh = self._fresh(ch, now)
        values: dict[str, object] = {'servo_id': ch.servo_id, 'cable': ch.cable,
                                     'mode': ch.mode, 'goal_rad': f'{ch.goal_rad:.4f}'}
        if st is not None:
            values.update(position_rad=f'{st.position_rad:.4f}',
                          velocity_rad_s=f'{st.velocity_rad_s:.3f}',
                          load_fraction=f'{st.load_fraction:.3f}',
                          temperature_c=f'{st.temperature_c:.0f}',
                          voltage_v=f'{st.voltage_v:.1f}',
                          torque='on' if st.torque_enabled else 'off',
                          hardware_errors=', '.join(st.errors) or 'none')
        values['tension_n'] = 'unknown' if ch.tension_n is None else f'{ch.tension_n:.3f}'
        if ch.tension_at is not None:
            values['tension_age_s'] = f'{max(0.0, now - ch.tension_at):.3f}'
        if ch.setpoint_n is not None:
            values['setpoint_n'] = f'{ch.setpoint_n:.3f}'
        values['tension_peak_n'] = f'{ch.tension_peak_n:.3f}'
        values['tension_limit_trips'] = ch.trips
        values['goals_clamped'] = ch.clamped
        if not self.connected:
            return ERROR, f'bus disconnected: {self.last_error}', values
        if ch.fault:
            return ERROR, f'fault: {", ".join(ch.fault)} (commands refused; clear_error)', values
        if ch.tripped:
            return ERROR, (f'tension over the {cfg.tension_limit_n:g} N limit: backing off '
                           'to the safe position'), values
        if cfg.require_tension and not fresh:
            if self.loaded(ch):
                return ERROR, 'no fresh tension on a loaded cable: holding', values
            return WARN, 'no fresh tension: pulling blocked', values
        if st is not None and st.errors:
            return WARN, ', '.join(st.errors), values
        if st is not None and st.temperature_c >= cfg.temperature_warn_c:
            return WARN, f'hot: {st.temperature_c:.0f} degC', values
        return OK, f'{ch.mode}, torque {values.get("torque", "?")}', values

    def bus_report(self) -> tuple[str, str, dict[str, object]]:
        values: dict[str, object] = {'connected': self.connected,
                                     'loop_hz': f'{self.loop_hz:.1f}',
                                     'cycles': self.cycles, 'comm_errors': self.comm_errors,
                                     'reconnects': self.reconnects,
                                     'connect_attempts': self.connect_attempts}
        cfg, recent, total = self.config, self.cycle_stats.recent(), self.cycle_stats.total()
        values.update(cycle_p50_ms=f'{recent.p50_s * 1e3:.2f}',
                      cycle_p99_ms=f'{recent.p99_s * 1e3:.2f}',
                      cycle_max_ms=f'{recent.max_s * 1e3:.2f}',
                      cycle_window=recent.cycles, late_cycles_recent=recent.late,
                      late_cycles=self.cycle_stats.late,
                      late_cycle_ms=f'{cfg.late_cycle_factor * 1e3 / cfg.rate_hz:.1f}',
                      cycle_p50_total_ms=f'{total.p50_s * 1e3:.2f}',
                      cycle_p99_total_ms=f'{total.p99_s * 1e3:.2f}',
                      cycle_max_total_ms=f'{total.max_s * 1e3:.2f}', cycles_total=total.cycles,
                      speed_limit_rad_s=f'{cfg.speed_limit_rad_s:g}',
                      watchdog_trips=self.watchdog_trips)
        for key, stats in (('arrival', self.tension_arrival_ages),
                           ('use', self.tension_use_ages)):
            ages = stats.recent()
            if ages.cycles:
                values.update({f'tension_age_{key}_p50_ms': f'{ages.p50_s * 1e3:.1f}',
                               f'tension_age_{key}_p99_ms': f'{ages.p99_s * 1e3:.1f}',
                               f'tension_age_{key}_max_ms': f'{ages.max_s * 1e3:.1f}'})
        watchdog = getattr(self.bus, 'watchdog_description', None)
        if watchdog:
            values['bus_watchdog'] = watchdog
        if self.last_error:
            values['last_error'] = self.last_error
        warnings = list(getattr(self.bus, 'warnings', []))
        if not self.connected:
            return ERROR, f'disconnected, retrying: {self.last_error}', values
        if warnings:
            return WARN, warnings[0], values
        if recent.late > LATE_WARN_FRACTION * recent.cycles:
            return WARN, (f'{recent.late} late cycles of the last {recent.cycles} (longest '
                          f'{recent.max_s * 1e3:.0f} ms): the PC is busy'), values
        return OK, f'connected, {self.loop_hz:.0f} Hz', values

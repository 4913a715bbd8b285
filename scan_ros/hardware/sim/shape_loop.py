"""Run the shape controller on a simulated rig the way the nodes do, without ROS.

Every servo cycle (``servo_hz``) the loop does what servo_node's bus thread does, with
servo_node's own :class:`~scan_ros.control.servo_loop.ServoLoop` and tension controller:
read the servos, apply the safety rules, write the goals. The load cells deliver at the
rig's display rate; a camera stand-in samples the rig's true tip at ``camera_fps`` and
delivers it ``camera_latency_s`` later (with optional Gaussian noise, or not at all while
``camera_on`` is False); the shape controller runs at ``control_hz`` on what has arrived,
as shape_controller_node does, and its setpoints go to the servo loop. Settled
(tension, tip) pairs go to the estimator, whose fit (instant on this clock) is offered
back to the controller as a new map.

The rig must run on a :class:`ManualClock`, which this loop advances: a run is
deterministic and takes no real time beyond the computing. Used by the tests and
bench/bench_shape_control.py; the figures of record come from the ROS run
(``scan_demo --protocol tip_targets``), whose camera renders and tracks real images.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from scan_ros import names
from scan_ros.control.servo_loop import ServoLoop, ServoLoopConfig
from scan_ros.control.shape_controller import ShapeController
from scan_ros.control.shape_estimator import ShapeEstimator
from scan_ros.control.shape_map import ShapeMap
from scan_ros.control.tension_controller import TensionController, TensionControllerConfig
from scan_ros.hardware.sim.backends import SimServoBus, SimTensionSensor
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig
from scan_ros.model import ScanModel


@dataclass
class ShapeTrace:
    """One row per control cycle (times on the rig's clock)."""

    t_s: list[float] = field(default_factory=list)
    goal_rad: list[float] = field(default_factory=list)
    reference_rad: list[float] = field(default_factory=list)
    true_angle_rad: list[float] = field(default_factory=list)
    true_tip_m: list[np.ndarray] = field(default_factory=list)       # (x, z)
    setpoint_a_n: list[float] = field(default_factory=list)
    setpoint_b_n: list[float] = field(default_factory=list)
    tension_a_n: list[float] = field(default_factory=list)           # true
    tension_b_n: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    settled: list[bool] = field(default_factory=list)
    saturated: list[str] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in vars(self).items()}


class ShapeLoop:
    """Servo loop + load cells + camera stand-in + shape controller on one rig."""

    def __init__(self, rig: SimulatedRig, clock: ManualClock, controller: ShapeController,
                 estimator: ShapeEstimator | None = None, servo_hz: float = 200.0,
                 control_hz: float = 50.0, camera_fps: float = 30.0,
                 camera_latency_s: float = 0.06, camera_noise_m: float = 0.0,
                 tension_latency_s: float = 0.0, seed: int = 0,
                 tension_controller: TensionControllerConfig | None = None,
                 servo_config: ServoLoopConfig | None = None) -> None:
        self.rig, self.clock, self.controller, self.estimator = rig, clock, controller, estimator
        self.servo_dt = 1.0 / servo_hz
        self.control_every = max(1, int(round(servo_hz / control_hz)))
        self.camera_period = 1.0 / camera_fps
        self.camera_latency = camera_latency_s
        self.camera_noise = camera_noise_m
        self.camera_on = True
        self.tension_latency = tension_latency_s
        self._readings: deque[tuple[float, dict[str, float]]] = deque()   # (measured, ...)
        self._rng = np.random.default_rng(seed)
        cfg = servo_config or ServoLoopConfig()
        tc = tension_controller or TensionControllerConfig()
        self.bus = SimServoBus(rig=rig)
        self.bus.open()
        self.bus.set_torque(True)
        self.loop = ServoLoop(self.bus, cfg, ['servo_a', 'servo_b'], list(names.CABLE_NAMES),
                              lambda: TensionController(tc), clock=clock)
        self.loop.connect()
        self.sensor = SimTensionSensor(rig=rig)
        self.sensor.open()
        self.tensions: dict[str, float] = {}
        self.tension_time: float | None = None
        self._frames: deque[tuple[float, float, np.ndarray]] = deque()  # (due, captured, tip)
        self._next_frame = clock()
        self.tip: np.ndarray | None = None
        self.tip_time: float | None = None
        self._cycle = 0
        self.refits = 0
        self.problems: list[str] = []
        self.trace = ShapeTrace()

    def goal_angle(self, angle_rad: float) -> None:
        self.controller.set_goal_angle(angle_rad, self.clock())

    def run(self, seconds: float, on_cycle: Callable[[float], None] | None = None) -> None:
        """Advance ``seconds`` of rig time (``on_cycle(t)`` before each control cycle)."""
        steps = int(round(seconds / self.servo_dt))
        for _ in range(steps):
            self.clock.advance(self.servo_dt)
            now = self.clock()
            self._tension(now)
            self._camera(now)
            if self._cycle % self.control_every == 0:
                if on_cycle is not None:
                    on_cycle(now)
                self._control(now)
            self._cycle += 1
            self.loop.cycle()

    def _tension(self, now: float) -> None:
        """The load cells' readings, delivered ``tension_latency_s`` after they were taken
        (to servo loop and controller alike, with their age, as over topics)."""
        measured = {r.channel: r.tension_n for r in self.sensor.poll(0.0)}
        if measured:
            self._readings.append((now, measured))
        while self._readings and self._readings[0][0] + self.tension_latency <= now:
            taken, values = self._readings.popleft()
            self.tensions.update(values)
            self.tension_time = taken
            self.loop.tension_measured(values, now - taken)

    def _camera(self, now: float) -> None:
        if now >= self._next_frame:
            self._next_frame += self.camera_period
            if self.camera_on:
                tip = self.rig.shape().tip_position_m[[0, 2]].copy()
                if self.camera_noise > 0:
                    tip += self._rng.normal(0.0, self.camera_noise, 2)
                self._frames.append((now + self.camera_latency, now, tip))
        while self._frames and self._frames[0][0] <= now:
            _, captured, tip = self._frames.popleft()
            self.tip, self.tip_time = tip, captured

    def _control(self, now: float) -> None:
        c = self.controller
        out = c.update(now, self.tip, self.tip_time, self.tensions or None, self.tension_time)
        if out.setpoints_n is not None:
            self.problems += self.loop.command_tensions(out.setpoints_n)
        pair = c.take_pair()
        if pair is not None and self.estimator is not None and self.estimator.add(pair):
            estimate = self.estimator.fit()
            if estimate is not None:
                self.refits += 1
                c.offer_map(ShapeMap(ScanModel(estimate.params), c.map.tension_limit_n,
                                     c.map.pretension_n, step_n=0.1),
                            {'estimated': True, 'samples': estimate.samples})
        shape = self.rig.shape()
        tr = self.trace
        tr.t_s.append(now)
        tr.goal_rad.append(c.goal.angle_rad if c.goal else math.nan)
        tr.reference_rad.append(c.reference_rad)
        tr.true_angle_rad.append(shape.bending_angle_rad)
        tr.true_tip_m.append(shape.tip_position_m[[0, 2]].copy())
        sp = out.setpoints_n or {}
        tr.setpoint_a_n.append(sp.get(names.CABLE_NAMES[0], math.nan))
        tr.setpoint_b_n.append(sp.get(names.CABLE_NAMES[1], math.nan))
        true = self.rig.tensions_n()
        tr.tension_a_n.append(true[names.CABLE_NAMES[0]])
        tr.tension_b_n.append(true[names.CABLE_NAMES[1]])
        tr.mode.append(out.mode)
        tr.settled.append(c.settled)
        tr.saturated.append(out.saturated)

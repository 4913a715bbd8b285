"""Run the tension controller on a simulated rig the way the servo node does, without ROS.

Each servo cycle (``loop_hz``): read the servo state, take the newest load-cell sample (the
display sends ``display_rate_hz`` samples per second), update the controller, write the goal.
The rig must run on a :class:`ManualClock`, which this loop advances, so a run is
deterministic and needs no real time. Used by the tests and by bench/bench_simrig.py.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from scan_ros.control.tension_controller import TensionController
from scan_ros.hardware.sim.backends import SimServoBus, SimTensionSensor
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig


@dataclass
class StepResult:
    """One setpoint step: how long the cable took to settle and how far it overshot."""

    setpoint_n: float
    start_n: float
    settle_s: float          # from the step to the last entry into the band (inf: never)
    overshoot_n: float       # farthest beyond the setpoint in the step's direction (>= 0)
    final_error_n: float     # true tension minus setpoint at the end of the hold


@dataclass
class LoopTrace:
    t_s: list[float] = field(default_factory=list)
    setpoint_n: list[float] = field(default_factory=list)
    tension_n: list[float] = field(default_factory=list)    # true
    measured_n: list[float] = field(default_factory=list)   # what the controller saw
    position_m: list[float] = field(default_factory=list)
    goal_m: list[float] = field(default_factory=list)
    steps: list[StepResult] = field(default_factory=list)


def staircase(top_n: float = 4.0, step_n: float = 0.5) -> list[float]:
    """The paper's free-bending protocol: 0 -> top in steps, then back down to 0."""
    n = int(round(top_n / step_n))
    up = [round(step_n * i, 9) for i in range(1, n + 1)]
    return up + up[-2::-1] + [0.0]


def run_tension_steps(rig: SimulatedRig, clock: ManualClock, controller: TensionController,
                      setpoints_n: list[float], hold_s: float = 2.0, loop_hz: float = 200.0,
                      cable: int = 0, band_n: float = 0.05,
                      on_cycle: Callable[[float], None] | None = None) -> LoopTrace:
    """Drive cable ``cable`` through ``setpoints_n``, each held ``hold_s``; returns the trace.

    ``on_cycle(t)`` (optional) is called every cycle with the time since the run started,
    before the cycle reads anything (tests unplug devices or apply tip loads from it).
    """
    servo_id = rig.servo_ids[cable]
    channel = rig.cables[cable]
    radius = rig.config.spool_radius_m
    bus = SimServoBus([servo_id], rig=rig)
    sensor = SimTensionSensor([channel], rig=rig)
    bus.open()
    sensor.open()
    bus.set_torque(True)
    dt = 1.0 / loop_hz
    position = bus.read_states()[servo_id].position_rad * radius
    controller.reset(position)
    latest: float | None = None
    latest_t = -np.inf
    trace = LoopTrace()
    t_start = clock()
    for setpoint in setpoints_n:
        start = rig.tension_n(channel)
        t_step = clock()
        first = len(trace.t_s)
        steps = int(round(hold_s * loop_hz))
        for _ in range(steps):
            clock.advance(dt)
            if on_cycle is not None:
                on_cycle(clock() - t_start)
            position = bus.read_states()[servo_id].position_rad * radius
            for reading in sensor.poll(0.0):
                latest, latest_t = reading.tension_n, rig.now()
            age = rig.now() - latest_t
            goal = controller.update(setpoint, latest, position, dt, tension_age_s=age)
            bus.write_goal_positions({servo_id: goal / radius})
            trace.t_s.append(clock())
            trace.setpoint_n.append(setpoint)
            trace.tension_n.append(rig.tension_n(channel))
            trace.measured_n.append(np.nan if latest is None else latest)
            trace.position_m.append(position)
            trace.goal_m.append(goal)
        trace.steps.append(_step_result(trace, first, t_step, setpoint, start, band_n))
    return trace


def _step_result(trace: LoopTrace, first: int, t_step: float, setpoint: float, start: float,
                 band: float) -> StepResult:
    t = np.asarray(trace.t_s[first:])
    tension = np.asarray(trace.tension_n[first:])
    error = tension - setpoint
    outside = np.flatnonzero(np.abs(error) > band)
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == error.size - 1:
        settle = float('inf')
    else:
        settle = float(t[outside[-1] + 1] - t_step)
    direction = 1.0 if setpoint >= start else -1.0
    overshoot = max(0.0, float(np.max(direction * error)))
    return StepResult(setpoint_n=setpoint, start_n=start, settle_s=settle,
                      overshoot_n=overshoot, final_error_n=float(error[-1]))

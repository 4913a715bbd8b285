"""Benchmark of the shape controller: tip_targets on the simulated rig, and its cycle time.

    python bench/bench_shape_control.py            # all figures
    python bench/bench_shape_control.py --loop     # the manual-clock figures only (~40 s)

The simulated manipulator differs from the controller's model as the issue asks (true E
-10 %, friction x1.5). Two runs:

* ``tip_targets_*``: the whole protocol through the demo (every node, one process, wall
  clock: the figures depend on how busy the machine is). ``tip_targets_closed_mean_mm`` /
  ``_max_mm`` and ``tip_targets_open_mean_mm`` / ``_max_mm``: true tip against the true
  manipulator's tip at the goal, over the settled targets, closed loop and feedforward
  only; ``tip_targets_settle_median_s`` / ``_max_s``; ``tip_targets_tracking_rms_mm``
  (the 0.05 Hz, +-90 deg sinusoid); ``tip_targets_run_s``. Targets (issue 12): closed mean
  <= 0.05 mm, max <= 0.15 mm, settle median <= 2 s, tracking RMS <= 0.2 mm, run < 120 s.
* ``shape_loop_*``: the controller against the same rig without ROS
  (:class:`scan_ros.hardware.sim.shape_loop.ShapeLoop`: the servo loop, load cells and a
  camera stand-in with 0.1 s latency, on a manual clock, so these do not depend on the
  machine): ``shape_loop_step_error_mm`` / ``_max_mm`` (true tip error, held after the
  controller reports settled, 30 deg steps 0 -> 150 deg and back, the online estimate on),
  ``shape_loop_settle_median_s`` / ``_max_s`` (goal to settled, as the controller says),
  ``shape_loop_sine_rms_mm`` (the sinusoid, after the steps: the true tip against the true
  manipulator's tip at the reference angle on the branch its knots hold, as the demo's
  report measures it; ``shape_loop_sine_rms_loading_mm`` always against the pulled
  branch's tip, which counts the 1.8 mm between the branches at 90 deg while the
  reference releases), ``shape_loop_sine_rms_late_tension_mm`` (the same, every tension
  reading delivered 50 ms late, as on a busy PC), and the wall time of one
  controller cycle, ``shape_controller_cycle_ms`` (median) and ``_p99_ms``.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

DEG = math.pi / 180
CONTROL_HZ = 25.0
STEP_TIMEOUT_S = 12.0
LATE_TENSION_S = 0.05


def _loop_parts():
    from scan_ros.control.shape_controller import ShapeControllerConfig
    from scan_ros.control.shape_map import LOADING, ShapeMap
    from scan_ros.model import ScanModel, load_parameters
    nominal = load_parameters()
    true = nominal.replace(youngs_modulus_pa=nominal.youngs_modulus_pa * 0.9,
                           friction_coefficient=nominal.friction_coefficient * 1.5)
    pretension = ShapeControllerConfig().pretension_n     # the shipped antagonist tension
    model_map = ShapeMap(ScanModel(nominal), 9.0, pretension, step_n=0.1)
    true_map = ShapeMap(ScanModel(true), 9.0, pretension, step_n=0.1)
    return true, model_map, true_map, LOADING


def _make_loop(true, model_map, estimate: bool = False, tension_latency_s: float = 0.0):
    from scan_ros.control.shape_controller import ShapeController, ShapeControllerConfig
    from scan_ros.control.shape_estimator import ShapeEstimator
    from scan_ros.hardware.sim.config import SimRigConfig
    from scan_ros.hardware.sim.shape_loop import ShapeLoop
    from scan_ros.hardware.sim.world import ManualClock, SimulatedRig
    clock = ManualClock()
    rig = SimulatedRig(SimRigConfig(youngs_modulus_pa=true.youngs_modulus_pa,
                                    friction_coefficient=true.friction_coefficient),
                       clock=clock)
    controller = ShapeController(model_map, ShapeControllerConfig())
    estimator = ShapeEstimator(model_map.params) if estimate else None
    loop = ShapeLoop(rig, clock, controller, estimator, control_hz=CONTROL_HZ,
                     camera_fps=20.0, camera_latency_s=0.1,
                     tension_latency_s=tension_latency_s)
    loop.run(0.3)                       # the camera's first frames before the first goal
    return loop


def _timed(loop, cycle_s: list[float]) -> None:
    """Time every controller cycle of ``loop`` (wall clock)."""
    update = loop.controller.update

    def timed_update(*args, **kwargs):
        started = time.perf_counter()
        try:
            return update(*args, **kwargs)
        finally:
            cycle_s.append(time.perf_counter() - started)
    loop.controller.update = timed_update


def shape_loop_figures(tension_latency_s: float = 0.0) -> dict[str, float]:
    true, model_map, true_map, loading = _loop_parts()
    cycle_s: list[float] = []
    loop = _make_loop(true, model_map, estimate=True, tension_latency_s=tension_latency_s)
    _timed(loop, cycle_s)
    errors, settle = [], []
    goals = [a * DEG for a in (30, 60, 90, 120, 150, 120, 90, 60, 30)]
    for goal in goals:
        loop.goal_angle(goal)
        start = loop.clock()
        while not loop.controller.settled and loop.clock() - start < STEP_TIMEOUT_S:
            loop.run(0.1)
        settle.append(loop.clock() - start)
        loop.run(0.5)                               # held: the figure is of the held tip
        tip = loop.rig.shape().tip_position_m[[0, 2]]
        errors.append(float(np.linalg.norm(tip - true_map.tip_for_angle(goal, loading))))
    amplitude, frequency = 90 * DEG, 0.05       # on the same loop: what it learnt stays
    loop.goal_angle(-amplitude)
    loop.run(8.0)
    start = loop.clock()
    sine: list[float] = []
    sine_loading: list[float] = []

    def stream(now: float) -> None:
        goal = -amplitude * math.cos(2 * math.pi * frequency * (now - start))
        loop.controller.set_goal_angle(goal, now)
        tip = loop.rig.shape().tip_position_m[[0, 2]]
        held = true_map.angle_of_tip(tip).branch      # the branch the knots hold (the report's)
        sine.append(float(np.linalg.norm(tip - true_map.tip_for_angle(goal, held))))
        sine_loading.append(float(np.linalg.norm(tip - true_map.tip_for_angle(goal, loading))))
    loop.run(1.0 / frequency, stream)
    cycles = np.asarray(cycle_s) * 1e3
    return {'shape_loop_step_error_mm': 1e3 * float(np.mean(errors)),
            'shape_loop_step_error_max_mm': 1e3 * float(np.max(errors)),
            'shape_loop_settle_median_s': float(np.median(settle)),
            'shape_loop_settle_max_s': float(np.max(settle)),
            'shape_loop_sine_rms_mm': 1e3 * math.sqrt(float(np.mean(np.square(sine)))),
            'shape_loop_sine_rms_loading_mm':
                1e3 * math.sqrt(float(np.mean(np.square(sine_loading)))),
            'shape_controller_cycle_ms': float(np.median(cycles)),
            'shape_controller_cycle_p99_ms': float(np.percentile(cycles, 99))}


def demo_figures() -> dict[str, float]:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from scan_ros.cli.demo import TIP_TARGETS, run_demo
    with tempfile.TemporaryDirectory(prefix='scan_bench_') as out:
        result = run_demo(out, protocol=TIP_TARGETS, say=lambda _text: None)
    if result.state != 'finished':
        raise RuntimeError(f'tip_targets run ended {result.state}')
    s = result.summary
    nan = float('nan')

    def get(key: str, field: str) -> float:
        value = (s.get(key) or {}).get(field)
        return nan if value is None else float(value)
    rms = s.get('tracking_rms_mm')
    return {'tip_targets_closed_mean_mm': get('closed_loop_tip_error_mm', 'mean'),
            'tip_targets_closed_max_mm': get('closed_loop_tip_error_mm', 'max'),
            'tip_targets_open_mean_mm': get('open_loop_tip_error_mm', 'mean'),
            'tip_targets_open_max_mm': get('open_loop_tip_error_mm', 'max'),
            'tip_targets_settle_median_s': get('settle_s', 'median'),
            'tip_targets_settle_max_s': get('settle_s', 'max'),
            'tip_targets_tracking_rms_mm': nan if rms is None else float(rms),
            'tip_targets_run_s': result.run_s}


def late_tension_figures() -> dict[str, float]:
    """The sinusoid again with every tension reading delivered 50 ms late (a busy PC):
    ``shape_loop_sine_rms_late_tension_mm`` (1.7 mm before the stream was led by the
    measured tension lag and its antagonist kept taut while unbending)."""
    figures = shape_loop_figures(tension_latency_s=LATE_TENSION_S)
    return {'shape_loop_sine_rms_late_tension_mm': figures['shape_loop_sine_rms_mm']}


def loop_figures() -> dict[str, float]:
    return {**shape_loop_figures(), **late_tension_figures()}


def run() -> dict[str, float]:
    return {**loop_figures(), **demo_figures()}


if __name__ == '__main__':
    figures = loop_figures() if '--loop' in sys.argv[1:] else run()
    for key, value in figures.items():
        print(f'{key:32s} {value:10.4g}')

"""shape_controller_node: commands the bending angle (or the tip) through tension setpoints.

Subscribes ``bending/goal`` (std_msgs/Float64, rad) and ``tip/goal`` (PointStamped in
scan_base: the reachable tip nearest to it), ``camera/tip`` and ``cable/tension``; every
cycle (``rate_hz``) it runs :class:`scan_ros.control.shape_controller.ShapeController`
and, while it has a goal, publishes ``cable/tension_setpoint`` for servo_node. The status
(JSON on ``shape_controller/status``, like ``experiment/status``) and /diagnostics say the
goal, the projected goal, the error, the mode (closed loop, feedforward only, holding) and
any saturation or refusal. Settled (tension, tracked tip) pairs refit E and the friction
in a worker thread (:mod:`scan_ros.control.shape_estimator`); the refitted model's map
replaces the nominal one once the controller is at rest.

Services: ``shape_controller/enable_feedback`` (SetBool: false = feedforward only),
``shape_controller/stop`` (drop the goal: nothing more is sent), ``shape_controller/reset``
(stop and go back to the nominal model, forgetting what was learnt).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.config import setting
from scan_ros.control.shape_controller import (
    FAULT,
    FEEDFORWARD,
    HOLDING,
    ShapeController,
    ShapeControllerConfig,
)
from scan_ros.control.shape_estimator import ShapeEstimator, refit_map
from scan_ros.control.shape_map import ShapeMap
from scan_ros.model import ScanModel, load_parameters
from scan_ros.model.inverse import UnreachableGoalError
from scan_ros.nodes import diagnostics as diag
from scan_ros.nodes.experiment_io import sample_time_s
from scan_ros.nodes.parameters import declare_config, validate_changes
from scan_ros.nodes.runner import run_node


@dataclass
class ShapeControllerNodeConfig(ShapeControllerConfig):
    """All parameters of shape_controller_node: the node, then the controller."""

    model_file: str = setting('', 'manipulator geometry/material YAML; empty = the shipped '
                              'config/scan_manipulator.yaml', read_only=True)
    youngs_modulus_pa: float = setting(
        0.0, "nominal Young's modulus [Pa]; > 0 overrides the model file", low=0.0,
        high=3e11, read_only=True)
    friction_coefficient: float = setting(
        -1.0, 'nominal knot friction; >= 0 overrides the model file', low=-1.0, high=0.99,
        read_only=True)
    rate_hz: float = setting(25.0, 'control cycles per second', low=1.0, high=500.0,
                             read_only=True)
    status_period_s: float = setting(0.2, 'shape_controller/status period [s]',
                                     low=0.01, high=10.0, read_only=True)
    setpoint_refresh_s: float = setting(
        0.25, 'unchanged setpoints are sent again this often (changed ones at once) [s]',
        low=0.01, high=10.0)
    map_step_n: float = setting(
        0.1, "tension step of the model's tabulated reachable shapes [N]", low=0.005,
        high=1.0, read_only=True)
    estimator_window: int = setting(12, 'settled pairs the online fit uses (the newest)',
                                    low=2, high=200, read_only=True)
    estimator_min_samples: int = setting(3, 'settled pairs before the first fit', low=1,
                                         high=200, read_only=True)
    frame_id: str = setting(names.BASE_FRAME, 'frame of tip goals (others are refused)',
                            read_only=True)


def _lower_priority() -> None:
    """The estimator's worker yields the CPU to the control and device threads."""
    try:
        os.nice(10)
    except (AttributeError, OSError):     # not on this platform: run as is
        pass


def nominal_parameters(cfg: ShapeControllerNodeConfig):
    """The model parameters the node starts from (file, then the overrides)."""
    params = load_parameters(cfg.model_file or None)
    changes: dict[str, float] = {}
    if cfg.youngs_modulus_pa > 0:
        changes['youngs_modulus_pa'] = cfg.youngs_modulus_pa
    if cfg.friction_coefficient >= 0:
        changes['friction_coefficient'] = cfg.friction_coefficient
    return params.replace(**changes) if changes else params


class ShapeControllerNode(Node):
    """ROS front of a ShapeController (see the module docs)."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', names.DEFAULT_NAMESPACE)
        super().__init__('shape_controller_node', **kwargs)
        self.config = cfg = declare_config(self, ShapeControllerNodeConfig)
        cfg.check()
        self.nominal = nominal_parameters(cfg)
        self.nominal_map = self._map(self.nominal)
        self.controller = ShapeController(self.nominal_map, cfg)
        self.estimator = ShapeEstimator(self.nominal, cfg.estimator_window,
                                        cfg.estimator_min_samples)
        self.add_on_set_parameters_callback(
            lambda params: validate_changes(ShapeControllerNodeConfig, params))
        self._lock = threading.RLock()          # status() is also called under it
        self._tip: tuple[float, float] | None = None
        self._tip_time: float | None = None
        self._tensions: dict[str, float] = {}
        self._tension_time: float | None = None
        self._fitting: Future | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._sent: tuple[float, dict[str, float]] | None = None   # last setpoints sent
        self._fitted: tuple[ShapeMap, dict] | None = None
        self._generation = 0          # bumped by reset: a fit started before is dropped
        self.goals = self.refusals = self.fits = 0
        self.last_fit_s = 0.0
        self._shut = False

        sensor = qos_profile_sensor_data
        self.create_subscription(Float64, names.BENDING_GOAL, self._on_bending_goal, 10)
        self.create_subscription(PointStamped, names.TIP_GOAL, self._on_tip_goal, 10)
        self.create_subscription(PointStamped, names.CAMERA_TIP, self._on_tip, sensor)
        self.create_subscription(JointState, names.TENSION, self._on_tension, sensor)
        self._setpoint_pub = self.create_publisher(JointState, names.TENSION_SETPOINT, 10)
        self._status_pub = self.create_publisher(String, names.SHAPE_STATUS, 10)
        self.create_service(SetBool, names.SHAPE_FEEDBACK, self._on_feedback)
        self.create_service(Trigger, names.SHAPE_STOP, self._on_stop)
        self.create_service(Trigger, names.SHAPE_RESET, self._on_reset)
        self._diag = diag.DiagnosticsPublisher(self)
        self.create_timer(1.0 / cfg.rate_hz, self._cycle)
        self.create_timer(cfg.status_period_s, self.publish_status)
        self.create_timer(1.0, self._publish_diagnostics)

    def _map(self, params) -> ShapeMap:
        cfg = self.config
        return ShapeMap(ScanModel(params), cfg.max_tension_n, cfg.pretension_n, cfg.map_step_n)

    # -- inputs --------------------------------------------------------------------------------
    def _on_bending_goal(self, msg: Float64) -> None:
        with self._lock:
            self._goal(lambda now: self.controller.set_goal_angle(msg.data, now),
                       f'bending goal {msg.data!r} rad')

    def _on_tip_goal(self, msg: PointStamped) -> None:
        p = msg.point
        frame = msg.header.frame_id
        with self._lock:
            if frame not in ('', self.config.frame_id):
                self.controller.refuse(ValueError(
                    f'tip goal in frame {frame!r}, expected {self.config.frame_id}'))
                self._refused(f'tip goal in frame {frame!r}')
                return
            self._goal(lambda now: self.controller.set_goal_tip((p.x, p.y, p.z), now),
                       f'tip goal ({p.x:.4g}, {p.y:.4g}, {p.z:.4g}) m')
            goal = self.controller.goal
            if goal is not None and goal.source == 'tip' and p.y:
                goal.projection_distance_m = math.hypot(goal.projection_distance_m, p.y)

    def _goal(self, accept, what: str) -> None:
        try:
            accept(time.monotonic())
        except (UnreachableGoalError, ValueError) as exc:
            self.controller.refuse(exc)
            self._refused(f'{what} refused: {exc}')
            return
        self.goals += 1
        if not self.controller.ref.stream:        # a stream's goals: the periodic status
            self.publish_status()

    def _refused(self, text: str) -> None:
        self.refusals += 1
        self.get_logger().warning(text, throttle_duration_sec=1.0)
        self.publish_status()

    def _on_tip(self, msg: PointStamped) -> None:
        if msg.header.frame_id not in ('', self.config.frame_id):
            return
        t = sample_time_s(msg.header.stamp, time.monotonic())
        with self._lock:
            self._tip, self._tip_time = (msg.point.x, msg.point.z), t

    def _on_tension(self, msg: JointState) -> None:
        t = sample_time_s(msg.header.stamp, time.monotonic())
        with self._lock:
            for name, value in zip(msg.name, msg.effort, strict=False):
                if name in names.CABLE_NAMES and math.isfinite(value):
                    self._tensions[name] = float(value)
            self._tension_time = t

    # -- services ------------------------------------------------------------------------------
    def _on_feedback(self, request, response):
        with self._lock:
            self.controller.set_feedback(request.data)
        response.success = True
        response.message = 'closed loop' if request.data else 'feedforward only'
        return response

    def _on_stop(self, request, response):
        with self._lock:
            self.controller.stop()
        response.success, response.message = True, 'goal dropped; no setpoints sent'
        self.publish_status()
        return response

    def _on_reset(self, request, response):
        with self._lock:
            self._generation += 1
            self._fitted = None
            self.estimator.reset()
            self.controller.reset(self.nominal_map)
        response.success = True
        response.message = 'goal dropped; nominal model, estimate forgotten'
        self.publish_status()
        return response

    # -- the cycle -----------------------------------------------------------------------------
    def _cycle(self) -> None:
        with self._lock:
            if self._fitted is not None:
                shape_map, info = self._fitted
                self._fitted = None
                self.controller.offer_map(shape_map, info)
            tensions = dict(self._tensions) if len(self._tensions) == 2 else None
            out = self.controller.update(time.monotonic(), self._tip, self._tip_time,
                                         tensions, self._tension_time)
            pair = self.controller.take_pair() if self.config.estimate else None
            if pair is not None and self.estimator.add(pair):
                self._start_fit()
        if out.setpoints_n is not None and self._due(out.setpoints_n):
            msg = JointState()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.name = list(out.setpoints_n)
            msg.effort = [float(v) for v in out.setpoints_n.values()]
            self._setpoint_pub.publish(msg)

    def _due(self, setpoints: dict[str, float]) -> bool:
        """Send setpoints that changed (by 0.1 mN) at once, unchanged ones every
        ``setpoint_refresh_s`` (so a restarted servo_node picks them up)."""
        now = time.monotonic()
        if self._sent is not None and now - self._sent[0] < self.config.setpoint_refresh_s \
                and all(abs(setpoints[c] - v) < 1e-4 for c, v in self._sent[1].items()):
            return False
        self._sent = (now, dict(setpoints))
        return True

    def _start_fit(self) -> None:
        """Refit E and the friction, and tabulate the new model, in a worker process (one
        at a time; the caller holds the lock). Seconds of Python on a busy PC: in this
        process they would hold the interpreter the device and control threads need."""
        if self._fitting is not None and not self._fitting.done():
            return
        cfg = self.config
        generation = self._generation
        added = self.estimator.added
        present = self.controller.pending_map or self.controller.map
        args = (self.nominal, list(self.estimator.samples), present.params,
                cfg.max_tension_n, cfg.pretension_n, cfg.map_step_n,
                cfg.estimator_min_samples)
        started = time.monotonic()
        try:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    max_workers=1, mp_context=multiprocessing.get_context('spawn'),
                    initializer=_lower_priority)
            self._fitting = self._pool.submit(refit_map, *args)
        except (OSError, RuntimeError) as exc:     # no worker process: fit in a thread
            self.get_logger().warning(f'estimator worker unavailable ({exc}); fitting in a '
                                      'thread', throttle_duration_sec=60.0)
            self._fitting = Future()
            thread = threading.Thread(target=self._fit_in_thread, args=(self._fitting, args),
                                      name='shape-estimator', daemon=True)
            thread.start()
        self._fitting.add_done_callback(
            lambda f: self._fit_done(f, generation, started, added))

    @staticmethod
    def _fit_in_thread(future: Future, args: tuple) -> None:
        try:
            future.set_result(refit_map(*args))
        except Exception as exc:  # noqa: BLE001 - reported by _fit_done
            future.set_exception(exc)

    def _fit_done(self, future: Future, generation: int, started: float, added: int) -> None:
        try:
            estimate, shape_map, problem = future.result()
        except Exception as exc:  # noqa: BLE001 - a failed fit leaves the model as it was
            estimate, shape_map, problem = None, None, f'fit failed: {type(exc).__name__}: {exc}'
        with self._lock:
            if generation != self._generation or self._shut:
                return
            self.estimator.last_problem = problem
            self.estimator.fitted(shape_map is not None, added)
            if self.estimator.ready():
                self._start_fit()                  # samples came during the fit
            if estimate is None:
                return
            self.estimator.estimate = estimate
            self.fits += 1
            self.last_fit_s = time.monotonic() - started
            if shape_map is not None:
                self._fitted = (shape_map, {
                    'estimated': True, 'samples': estimate.samples,
                    'mean_residual_m': estimate.mean_residual_m,
                    'fitted': list(estimate.fitted)})

    # -- outputs -------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        with self._lock:
            out = self.controller.status()
            out['estimator'] = {'samples': len(self.estimator.samples), 'fits': self.fits,
                                'last_problem': self.estimator.last_problem}
        return out

    def publish_status(self) -> None:
        try:
            self._status_pub.publish(String(data=json.dumps(self.status(), allow_nan=False)))
        except Exception:  # noqa: BLE001 - the context is going down
            pass

    def _publish_diagnostics(self) -> None:
        s = self.status()
        mode = s['mode']
        if mode == FAULT:
            level = diag.ERROR
        elif mode in (HOLDING, FEEDFORWARD) or s['saturated'] or s['refused']:
            level = diag.WARN
        else:
            level = diag.OK
        text = s['message'] if not s['refused'] else f"{s['message']}; refused: {s['refused']}"
        values = {'mode': mode, 'goal_rad': s['goal_rad'], 'goal_tip_m': s['goal_tip_m'],
                  'projection_distance_m': s['projection_distance_m'],
                  'measured_rad': s['measured_rad'], 'error_rad': s['error_rad'],
                  'tip_error_m': s['tip_error_m'], 'saturated': s['saturated'] or 'no',
                  'branch': s['branch'], 'settled': s['settled'],
                  'setpoints_n': s['setpoints_n'], 'predicted_strain': s['predicted_strain'],
                  'refused_reason': s['refused_reason'] or 'none',
                  'youngs_modulus_pa': s['model']['youngs_modulus_pa'],
                  'friction_coefficient': s['model']['friction_coefficient'],
                  'estimator_samples': s['estimator']['samples'],
                  'estimator_fits': s['estimator']['fits'],
                  'estimator_problem': s['estimator']['last_problem'] or 'none',
                  'goals': self.goals, 'refusals': self.refusals}
        self._diag.publish([diag.status(self._diag.name('control'), level, text,
                                        values=values)])

    def shutdown(self) -> None:
        """Drop the goal (nothing more is sent); a fit in progress is discarded."""
        with self._lock:
            self._shut = True
            self.controller.stop()
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


def main(args: list[str] | None = None) -> int:
    return run_node('shape_controller_node', ShapeControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())

"""experiment_node: runs a protocol over ROS, records the run, leaves the rig safe.

The protocol runs in its own thread (the executor keeps serving subscriptions and services
while it waits for a step to settle). Every topic of the run is recorded into
``<output_dir>/<run>/`` (MCAP segments + run.mcap, steps.csv/jsonl, run.json).
Abort, the end of the protocol, an error, Ctrl-C and every other signal that would end the
process (SIGTERM, SIGHUP...: :mod:`scan_ros.stop_signals`) all end the same way: tension
setpoints 0, tip force 0, ``servo/release``, torque off, recording closed.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.config import ConfigError, check_value, field_info
from scan_ros.experiments.protocols import TIP_TARGETS, ProtocolConfig, Step, build_steps
from scan_ros.experiments.runner import (
    ExperimentAbortedError,
    Progress,
    ProtocolRunner,
    SettleConfig,
)
from scan_ros.experiments.settings import ExperimentConfig
from scan_ros.experiments.tip_targets import TipTargetsRunner
from scan_ros.nodes import diagnostics as diag
from scan_ros.nodes.experiment_io import Latest, RosRigIO, now_s, sample_time_s
from scan_ros.nodes.parameters import declare_config, validate_changes
from scan_ros.nodes.runner import (
    asks_for_help,
    node_usage,
    one_line,
    report_failure,
    report_signal,
    spin,
    stop_executor,
)
from scan_ros.nodes.shape_io import ShapeLinks, ShapeRosRigIO
from scan_ros.recording import write_run_info
from scan_ros.stop_signals import StopSignals, say


class ExperimentNode(Node):
    """Runs the configured protocol on ``experiment/start`` (or at once with autostart)."""

    def __init__(self, namespace: str = names.DEFAULT_NAMESPACE, **kwargs: Any) -> None:
        super().__init__('experiment_node', namespace=namespace, **kwargs)
        self.config = declare_config(self, ExperimentConfig)
        self.protocol_config = declare_config(self, ProtocolConfig)
        self.settle_config = declare_config(self, SettleConfig)
        self.protocol_config.check()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.run_info_extra: dict[str, Any] = {}   # bringup adds e.g. the simulated truth
        self.latest = Latest()
        self.last_run_dir: Path | None = None
        self.last_error = ''
        self.unsettled_steps = 0
        self._progress = Progress('', 0, 0, float('nan'), 'idle')
        self._thread: threading.Thread | None = None
        self.abort_event = threading.Event()
        self.confirm_event = threading.Event()
        self._done = threading.Event()
        self._setpoints: dict[str, float] = {c: 0.0 for c in names.CABLE_NAMES}
        self._holding = False
        self._state_lock = threading.Lock()

        data = ReentrantCallbackGroup()
        control = MutuallyExclusiveCallbackGroup()
        self._clients_group = ReentrantCallbackGroup()
        self.recording_group = ReentrantCallbackGroup()
        sensor = qos_profile_sensor_data
        self.create_subscription(JointState, names.TENSION, self._on_tension, sensor,
                                 callback_group=data)
        self.create_subscription(PointStamped, names.CAMERA_TIP, self._on_tip, sensor,
                                 callback_group=data)
        self.create_subscription(PointStamped, names.MODEL_TIP, self._on_model_tip, 10,
                                 callback_group=data)
        # needed only when a step is recorded: kept as bytes, decoded then (see Latest)
        for key, msg_type, topic, qos in (
                ('servo', JointState, names.SERVO_STATE, sensor),
                ('displacement', JointState, names.CABLE_STATE, sensor),
                ('backbone', PathMsg, names.CAMERA_BACKBONE, sensor),
                ('model_backbone', PathMsg, names.MODEL_PATH, 10)):
            self.create_subscription(msg_type, topic, self._keeper(key), qos, raw=True,
                                     callback_group=data)
        self._setpoint_pub = self.create_publisher(JointState, names.TENSION_SETPOINT, 10)
        self._sim_wrench_pub = self.create_publisher(WrenchStamped, names.SIM_TIP_WRENCH, 10)
        self._model_wrench_pub = self.create_publisher(WrenchStamped, names.MODEL_TIP_WRENCH, 10)
        self._status_pub = self.create_publisher(String, names.EXPERIMENT_STATUS, 10)
        self._prompt_pub = self.create_publisher(String, names.EXPERIMENT_PROMPT, 10)
        self.create_service(Trigger, names.EXPERIMENT_START, self._on_start, callback_group=control)
        self.create_service(Trigger, names.EXPERIMENT_ABORT, self._on_abort, callback_group=control)
        self.create_service(Trigger, names.EXPERIMENT_CONFIRM, self._on_confirm,
                            callback_group=control)
        self.release_client = self.create_client(Trigger, names.SERVO_RELEASE,
                                           callback_group=self._clients_group)
        self.torque_client = self.create_client(SetBool, names.SERVO_TORQUE,
                                          callback_group=self._clients_group)
        self.shape_links = ShapeLinks(self, data)   # tip_targets: the controller, the truth
        self._diag = diag.DiagnosticsPublisher(self)
        self.create_timer(self.config.status_period_s, self._tick, callback_group=control)
        self.create_timer(1.0, self._publish_diagnostics, callback_group=control)
        if self.config.autostart:
            self._autostart_timer = self.create_timer(0.1, self._autostart, callback_group=control)

    # -- parameters ---------------------------------------------------------------------------
    def _check_parameters(self, params):
        for cls in (ExperimentConfig, ProtocolConfig, SettleConfig):
            result = validate_changes(cls, params)
            if not result.successful:
                return result
        if self.running:
            changing = ', '.join(sorted(p.name for p in params))
            return SetParametersResult(
                successful=False, reason=f'cannot change {changing} while a run is in progress')
        return SetParametersResult(successful=True)

    def _reload_parameters(self) -> None:
        """Take the present parameter values (they may have been set since start-up)."""
        for cls, attr in ((ExperimentConfig, 'config'), (ProtocolConfig, 'protocol_config'),
                          (SettleConfig, 'settle_config')):
            values = {}
            for f, default in field_info(cls):
                value = self.get_parameter(f.name).value
                if isinstance(default, list) and value is None:
                    value = []
                values[f.name] = check_value(cls, f.name, value, default)
            setattr(self, attr, cls(**values))
        self.protocol_config.check()

    # -- subscriptions --------------------------------------------------------------------------
    def _on_tension(self, msg: JointState) -> None:
        now = sample_time_s(msg.header.stamp, now_s())
        with self.latest.lock:
            for name, value in zip(msg.name, msg.effort, strict=False):
                self.latest.tensions[name] = float(value)
            self.latest.tension_stamp = now

    def _keeper(self, key: str):
        def keep(data: bytes) -> None:
            self.latest.store(key, data)
        return keep

    def _on_tip(self, msg: PointStamped) -> None:
        now = sample_time_s(msg.header.stamp, now_s())
        with self.latest.lock:
            self.latest.tip = np.array([msg.point.x, msg.point.y, msg.point.z])
            self.latest.tip_stamp = now

    def _on_model_tip(self, msg: PointStamped) -> None:
        now = now_s()
        with self.latest.lock:
            self.latest.model_tip = np.array([msg.point.x, msg.point.y, msg.point.z])
            self.latest.model_stamp = now

    # -- services ---------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def progress_state(self) -> Progress:
        return self._progress

    def _on_start(self, request, response):
        ok, message = self.start()
        response.success, response.message = ok, message
        return response

    def _on_abort(self, request, response):
        response.success = self.running
        response.message = 'aborting' if self.running else 'no run in progress'
        self.abort()
        return response

    def _on_confirm(self, request, response):
        waiting = self._progress.state == 'waiting_operator'
        self.confirm_event.set()
        response.success = waiting
        response.message = 'confirmed' if waiting else 'nothing to confirm right now'
        return response

    def _autostart(self) -> None:
        self.destroy_timer(self._autostart_timer)
        ok, message = self.start()
        if not ok:
            self.get_logger().error(message)

    # -- run control --------------------------------------------------------------------------
    def start(self) -> tuple[bool, str]:
        """Start a run in the background; (accepted, message)."""
        with self._state_lock:
            if self.running:
                return False, 'a run is already in progress'
            try:
                self._reload_parameters()
                steps = build_steps(self.protocol_config)
            except ConfigError as exc:
                return False, str(exc)
            run_dir = self._new_run_dir()
            self.abort_event.clear()
            self.confirm_event.clear()
            self._done.clear()
            self.last_run_dir = run_dir
            self.last_error = ''
            self.unsettled_steps = 0
            self._thread = threading.Thread(target=self._run, args=(steps, run_dir),
                                            name='experiment', daemon=True)
            self._thread.start()
            return True, str(run_dir)

    def abort(self) -> None:
        self.abort_event.set()
        self.confirm_event.set()

    def wait_done(self, timeout_s: float | None = None) -> bool:
        """Block until the run in progress has ended (True) or the timeout passed."""
        return self._done.wait(timeout_s)

    def _new_run_dir(self) -> Path:
        base = self.config.output_dir or os.environ.get('SCAN_RUNS_DIR', '') or 'scan_runs'
        name = self.config.run_name or (
            datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ') + '_' +
            self.protocol_config.protocol)
        path = Path(base).expanduser().resolve() / name
        k = 1
        while path.exists():
            k += 1
            path = path.with_name(f'{name}_{k}')
        return path

    def _run(self, steps: list[Step], run_dir: Path) -> None:
        info: dict[str, Any] = {
            'protocol': self.protocol_config.protocol, 'state': 'running',
            'started_utc': datetime.now(UTC).isoformat(),
            'namespace': self.get_namespace(), 'rig': self.config.rig,
            'experiment': asdict(self.config), 'protocol_config': asdict(self.protocol_config),
            'settle': asdict(self.settle_config), 'steps': len(steps),
            'step_labels': [s.label for s in steps], **self.run_info_extra}
        tip_targets = self.protocol_config.protocol == TIP_TARGETS
        io = (ShapeRosRigIO if tip_targets else RosRigIO)(self, run_dir, steps)
        try:
            run_dir.mkdir(parents=True, exist_ok=False)
            write_run_info(run_dir, info)
            io.open_recording(info)
            self.get_logger().info(f'run {run_dir.name}: {len(steps)} steps, '
                                   f'recording into {run_dir}')
            io.wait_ready()
            if self.config.enable_torque:
                io.switch_torque_on()
            if tip_targets:
                TipTargetsRunner(steps, io, self.settle_config).run()
            else:
                ProtocolRunner(steps, io, self.settle_config).run()
            info['state'] = 'finished'
        except ExperimentAbortedError:
            info['state'] = 'aborted'
            self.get_logger().warning(f'run {run_dir.name} aborted')
        except Exception as exc:  # noqa: BLE001 - reported, never kills the node
            info['state'] = 'failed'
            self.last_error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            info['error'] = self.last_error
            self.get_logger().error(f'run {run_dir.name} failed: {self.last_error}')
            self.set_progress(Progress(self.protocol_config.protocol, 0, len(steps),
                                        float('nan'), 'failed', message=self.last_error))
        finally:
            try:
                io.safe_stop()  # already done by the runner unless it never started
            except Exception as stop_exc:  # noqa: BLE001
                self.get_logger().error(f'safe stop failed: {stop_exc}')
            info['finished_utc'] = datetime.now(UTC).isoformat()
            info['steps_recorded'] = io.rows
            info['unsettled_steps'] = self.unsettled_steps
            try:
                merged = io.close_recording()
                info['recording'] = merged.name if merged else ''
                info['messages'] = io.messages
                write_run_info(run_dir, info)
            except Exception as exc:  # noqa: BLE001
                self.get_logger().error(f'closing the recording failed: {exc}')
            self._done.set()

    # -- outputs ------------------------------------------------------------------------------
    def set_progress(self, progress: Progress) -> None:
        self._progress = progress
        self._publish_status()

    def _publish_status(self) -> None:
        payload = self._progress.as_dict()
        payload['run'] = str(self.last_run_dir or '')
        try:
            self._status_pub.publish(String(data=json.dumps(payload, allow_nan=False)))
        except Exception:  # noqa: BLE001 - context going down
            pass

    def publish_setpoints(self, setpoints: dict[str, float], hold: bool = True) -> None:
        self._setpoints = dict(setpoints)
        self._holding = hold
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(setpoints)
        msg.effort = [float(v) for v in setpoints.values()]
        self._setpoint_pub.publish(msg)

    def publish_tip_force(self, force_n: tuple[float, float, float], sim: bool) -> None:
        msg = WrenchStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.BASE_FRAME
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = map(float, force_n)
        if sim:
            self._sim_wrench_pub.publish(msg)
        self._model_wrench_pub.publish(msg)

    def publish_prompt(self, text: str) -> None:
        self._prompt_pub.publish(String(data=text))

    def _tick(self) -> None:
        self._publish_status()
        if self.running and self._holding:
            self.publish_setpoints(self._setpoints)  # refresh: a late subscriber sees it too

    def _publish_diagnostics(self) -> None:
        p = self._progress
        if p.state == 'failed':
            level, text = diag.ERROR, f'run failed: {self.last_error or p.message}'
        elif self.unsettled_steps:
            level, text = diag.WARN, f'{self.unsettled_steps} steps did not settle'
        else:
            level, text = diag.OK, p.state if not self.running else p.line()
        eta = p.as_dict()['eta_s']
        self._diag.publish([diag.status(self._diag.name('protocol'), level, text, values={
            'state': p.state, 'step': p.step, 'steps': p.steps,
            'eta_s': 'unknown' if eta is None else eta,
            'run': str(self.last_run_dir or '')})])

    # -- shutdown ---------------------------------------------------------------------------
    def shutdown(self, executor=None, timeout_s: float = 10.0) -> None:
        """Abort a run in progress and wait for its safe stop and the recording to close.

        ``executor`` (not spinning any more, e.g. after Ctrl-C) is spun here so the safe
        stop's service calls can complete.
        """
        if not self.running:
            return
        self.get_logger().warning('shutting down: aborting the run in progress')
        self.abort()
        deadline = time.monotonic() + timeout_s
        while self.running and time.monotonic() < deadline:
            if executor is not None:
                try:
                    executor.spin_once(timeout_sec=0.05)
                except Exception:  # noqa: BLE001 - context already gone
                    time.sleep(0.05)
            else:
                time.sleep(0.05)
        if self._thread is not None:
            self._thread.join(timeout=max(0.0, deadline - time.monotonic()))


def main(args: list[str] | None = None) -> int:
    """Like scan_ros.nodes.runner.run_node (the same stop signals), but with a multi-threaded
    executor and the context kept up after a signal, so the run's safe stop can publish the
    zero setpoints and call servo/release and torque off."""
    if asks_for_help(args):
        print(node_usage('experiment_node'))
        return 0
    try:
        with StopSignals() as signals:
            return _main(args, signals)
    except KeyboardInterrupt:     # a stop held back while the process started: nothing ran
        return 0


def _main(args: list[str] | None, signals: StopSignals) -> int:
    code = 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = MultiThreadedExecutor(num_threads=4)
    try:
        with signals.deferred():
            node = ExperimentNode()
        executor.add_node(node)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        report_signal('experiment_node', signals)
    except (ConfigError, ParameterException, NameValidationException) as exc:
        say(f'experiment_node: error: {one_line(exc)}')
        code = 2
    except Exception as exc:  # noqa: BLE001 - one line, no traceback; safe stop below
        code = report_failure('experiment_node', exc, signals)
    finally:
        if node is not None:
            node.shutdown(executor)
        for exc in stop_executor(executor):     # the callbacks in flight first
            say(f'experiment_node: a callback failed while stopping: {one_line(exc)}')
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())

"""The experiment node's view of the rig: latest measurements and the runner's RigIO.

:class:`Latest` holds what the subscriptions last delivered (thread-safe);
:class:`RosRigIO` implements :class:`scan_ros.experiments.runner.RigIO` over the experiment
node's publishers and service clients, and feeds the recording and the step table.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.experiments.protocols import Step
from scan_ros.experiments.runner import ExperimentAbortedError, Progress, RigIO, Snapshot
from scan_ros.recording import SegmentedMcapWriter, StepLog

if TYPE_CHECKING:
    from scan_ros.nodes.experiment_node import ExperimentNode


def now_s() -> float:
    return time.monotonic()


def sample_time_s(stamp, received_s: float) -> float:
    """When a stamped sample was taken, on the monotonic clock of ``now_s``.

    The devices stamp their messages with the time of the measurement (load-cell frame,
    camera exposure), on the ROS clock (system time). Processing and transport delay a
    sample, so the settle detector must not take a camera frame exposed before the step
    began as one of the step's: its age (now - stamp) is subtracted from the reception
    time. Unset, future or implausible stamps fall back to the reception time.
    """
    stamp_s = stamp.sec + stamp.nanosec * 1e-9
    if stamp_s <= 0.0:
        return received_s
    age = time.time() - stamp_s
    if not -0.05 <= age <= 10.0:
        return received_s
    return received_s - max(age, 0.0)


def path_points(msg: PathMsg) -> np.ndarray:
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                     for p in msg.poses], dtype=float).reshape(-1, 3)


class Latest:
    """Thread-safe latest measurements (filled by subscription callbacks).

    Tensions and tips are kept decoded (the settle detector looks at them every poll); the
    high-rate or large messages needed only when a step is recorded (servo states at the
    bus rate, backbones) are kept as the CDR bytes of the newest message and decoded by
    ``snapshot(full=True)``: decoding hundreds of JointStates a second in Python only to
    throw them away would take the interpreter from the servo and camera threads.
    """

    RAW_TYPES = {'servo': JointState, 'displacement': JointState, 'backbone': PathMsg,
                 'model_backbone': PathMsg}

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.tensions: dict[str, float] = {}
        self.tension_stamp: float | None = None
        self.tip: np.ndarray | None = None
        self.tip_stamp: float | None = None
        self.model_tip: np.ndarray | None = None
        self.model_stamp: float | None = None
        self.raw: dict[str, bytes] = {}

    def store(self, key: str, data: bytes) -> None:
        self.raw[key] = data          # one reference swap: atomic under the GIL

    def _decoded(self, key: str):
        data = self.raw.get(key)
        return None if data is None else deserialize_message(data, self.RAW_TYPES[key])

    def snapshot(self, full: bool = False) -> Snapshot:
        with self.lock:
            snap = Snapshot(
                time_s=now_s(), tensions_n=dict(self.tensions),
                tension_stamp_s=self.tension_stamp,
                tip_m=None if self.tip is None else self.tip.copy(), tip_stamp_s=self.tip_stamp,
                model_tip_m=None if self.model_tip is None else self.model_tip.copy(),
                model_stamp_s=self.model_stamp)
        if full:
            servo, disp = self._decoded('servo'), self._decoded('displacement')
            if servo is not None:
                snap.servo_positions_rad = dict(zip(servo.name, map(float, servo.position),
                                                    strict=False))
            if disp is not None:
                snap.cable_displacements_m = dict(zip(disp.name, map(float, disp.position),
                                                      strict=False))
            backbone, model = self._decoded('backbone'), self._decoded('model_backbone')
            snap.backbone_m = None if backbone is None else path_points(backbone)
            snap.model_backbone_m = None if model is None else path_points(model)
        return snap


class RosRigIO(RigIO):
    """The runner's view of the rig, over the node's topics and services."""

    def __init__(self, node: ExperimentNode, run_dir: Path, steps: list[Step]) -> None:
        self.node = node
        self.run_dir = run_dir
        self.steps = steps
        self.writer: SegmentedMcapWriter | None = None
        self.recorder = None
        self.log: StepLog | None = None
        self.rows = 0
        self._stopped = False
        self.call_problem = ''       # why the last service call failed

    @property
    def messages(self) -> int:
        return self.writer.messages if self.writer else 0

    # recording
    def open_recording(self, info: dict[str, Any]) -> None:
        if not self.node.config.record:
            return
        from scan_ros.recording.ros_recorder import TopicRecorder
        self.writer = SegmentedMcapWriter(self.run_dir, metadata={
            'protocol': info['protocol'], 'rig': info['rig'], 'started_utc': info['started_utc']})
        self.writer.start_segment('prepare')
        self.recorder = TopicRecorder(self.node, self.writer, rescan_period_s=0.5,
                                      callback_group=self.node.recording_group)
        self.recorder.scan()

    def close_recording(self) -> Path | None:
        if self.log is not None:
            self.log.close()
        if self.recorder is not None:
            self.recorder.stop()
        if self.writer is not None:
            return self.writer.close(merge=True)
        return None

    # RigIO
    def now(self) -> float:
        return now_s()

    def wait(self, seconds: float) -> None:
        if self.node.abort_event.wait(seconds):
            raise ExperimentAbortedError()

    def snapshot(self, full: bool = False) -> Snapshot:
        return self.node.latest.snapshot(full)

    def set_tensions(self, setpoints_n: dict[str, float]) -> None:
        self.node.publish_setpoints(setpoints_n)

    def apply_tip_force(self, step: Step) -> None:
        node = self.node
        if node.config.rig == 'sim':
            node.publish_tip_force(step.tip_force_n, sim=True)
            return
        if not step.prompt:
            node.publish_tip_force(step.tip_force_n, sim=False)
            return
        node.confirm_event.clear()
        node.publish_prompt(step.prompt)
        node.get_logger().info(f'operator: {step.prompt} Then call experiment/confirm.')
        timeout = node.config.confirm_timeout_s
        start = time.monotonic()
        while not node.confirm_event.wait(0.1):
            if timeout > 0 and time.monotonic() - start > timeout:
                raise TimeoutError(f'the operator did not confirm "{step.label}" within '
                                   f'{timeout:.0f} s')
        if node.abort_event.is_set():
            raise ExperimentAbortedError()
        node.publish_prompt('')
        node.publish_tip_force(step.tip_force_n, sim=False)

    def step_started(self, step: Step) -> None:
        if self.writer is not None:
            self.writer.start_segment(f'step{step.index + 1:03d}_{step.label}',
                                      {'step': str(step.index + 1), 'label': step.label})
        if self.recorder is not None:
            self.recorder.scan()

    def step_finished(self, step: Step, record: dict[str, Any]) -> None:
        if self.log is None:
            columns = [k for k, v in record.items()
                       if not isinstance(v, (list, tuple, dict, np.ndarray)) and v is not None]
            self.log = StepLog(self.run_dir, columns)
        self.log.append(record)
        self.rows += 1
        if not record['settled']:
            self.node.unsettled_steps += 1
            self.node.get_logger().warning(
                f'step {step.index + 1} ({step.label}) did not settle within '
                f'{self.node.settle_config.settle_timeout_s:.1f} s '
                f'({record.get("settle_problem") or "?"}); recorded anyway')

    def progress(self, progress: Progress) -> None:
        self.node.set_progress(progress)
        if progress.state in ('running', 'finished'):
            self.node.get_logger().info(progress.line())

    def wait_ready(self) -> None:
        """Wait until tensions, the tracked tip (when required) and the servo states
        arrive: torque is switched on only once servo_node publishes, i.e. its bus is up."""
        node = self.node
        need_tip = node.settle_config.require_tip
        need_servo = node.config.enable_torque
        deadline = time.monotonic() + node.config.ready_timeout_s
        while True:
            snap = self.snapshot()
            missing = []
            if snap.tension_stamp_s is None or not all(
                    c in snap.tensions_n for c in names.CABLE_NAMES):
                missing.append(f'{names.TENSION} (is tension_node running?)')
            if need_tip and snap.tip_stamp_s is None:
                missing.append(f'{names.CAMERA_TIP} (is camera_node running?)')
            if need_servo and 'servo' not in node.latest.raw:
                missing.append(f'{names.SERVO_STATE} (is servo_node running?)')
            elif need_servo and not node.torque_client.service_is_ready():
                # a service is discovered after the topics on a busy machine
                missing.append(f'the {names.SERVO_TORQUE} service (is servo_node running?)')
            if not missing:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f'no {" and no ".join(missing)} within '
                                   f'{node.config.ready_timeout_s:.0f} s')
            self.wait(0.05)

    def _call(self, client, request, what: str, timeout_s: float | None = None) -> bool:
        node = self.node
        timeout = node.config.service_timeout_s if timeout_s is None else timeout_s
        if not client.wait_for_service(timeout_sec=min(timeout, 1.0)):
            self.call_problem = f'{what}: service {client.srv_name} not available'
            node.get_logger().warning(self.call_problem)
            return False
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            self.call_problem = f'{what}: no answer within {timeout:.1f} s'
            node.get_logger().warning(self.call_problem)
            return False
        result = future.result()
        ok = bool(getattr(result, 'success', False))
        if not ok:
            self.call_problem = f'{what}: {getattr(result, "message", "refused")}'
            node.get_logger().warning(self.call_problem)
        return ok

    def switch_torque_on(self) -> None:
        """Torque on before the first step, or the run fails here: with the servos limp
        every step would time out and the run end as 'did not settle' much later. A busy
        machine gets the ready timeout for the answer, not only the service timeout."""
        timeout = max(self.node.config.service_timeout_s, self.node.config.ready_timeout_s)
        if not self._call(self.node.torque_client, SetBool.Request(data=True), 'torque on',
                          timeout_s=timeout):
            raise RuntimeError(f'servo_node did not switch torque on ({self.call_problem})')

    def safe_stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        node = self.node
        if self.writer is not None:
            try:
                self.writer.start_segment('safe_stop')
            except Exception:  # noqa: BLE001 - the recording may be closed already
                pass
        zero = {c: 0.0 for c in names.CABLE_NAMES}
        node.publish_setpoints(zero, hold=False)
        node.publish_tip_force((0.0, 0.0, 0.0), sim=node.config.rig == 'sim')
        if node.config.rig == 'bench':
            node.publish_prompt('Run over: remove the load from the tip.')
        released = self._call(node.release_client, Trigger.Request(), 'release cables')
        torque_off = self._call(node.torque_client, SetBool.Request(data=False), 'torque off')
        if released and torque_off:
            node.get_logger().info('rig left safe: setpoints 0, cables released, torque off')
        else:
            node.get_logger().warning(
                'setpoints 0 sent, but servo_node did not confirm the release and torque off '
                '(its own shutdown turns torque off when it exits)')

"""camera_node: tracks the manipulator's tip and backbone in camera frames.

Frames come from a V4L2 camera, a replayed file, a sensor_msgs/Image topic or the simulated
camera (``source``), captured in a thread that keeps only the newest frame. Each new frame
is tracked (scan_ros.tracking) and, when the result passes the plausibility checks,
published as camera/tip and camera/backbone in scan_base metres; with a model prediction
on model/tip, camera/tip_error = measured - predicted. A lost track publishes nothing and
says why on /diagnostics. An annotated JPEG goes to camera/debug_image/compressed only
when ``publish_debug_image`` is true.

A calibration file that cannot be read yet (the virtual bench writes its camera's
calibration when it starts) is tried again every second. Once a calibration with the
camera's intrinsics is loaded, the camera's pose in scan_base goes to /tf_static
(scan_base -> scan_camera_optical), where tf2_msgs is installed.

In-process use (the simulated rig): pass ``frame_source=`` (any FrameSource) or, for the
built-in simulated camera, ``shape_source=`` (a callable returning the current Shape).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseStamped, TransformStamped, Vector3Stamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from rclpy.time import Time
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CompressedImage, Image

from scan_ros import names
from scan_ros.config import ConfigError, field_info, from_mapping
from scan_ros.hardware.camera.config import CameraNodeConfig, CameraSourceConfig, make_source
from scan_ros.hardware.camera.pushed import PushSource, image_from_fields
from scan_ros.hardware.camera.sim import (
    SimCameraConfig,
    SimulatedCamera,
    sim_camera_model,
    sim_style,
)
from scan_ros.hardware.camera.source import CameraError, FrameGrabber, FrameSource, quiet_opencv
from scan_ros.nodes import diagnostics as diag
from scan_ros.nodes.parameters import declare_config, validate_changes
from scan_ros.nodes.runner import run_node
from scan_ros.tracking.annotate import annotate
from scan_ros.tracking.calibration import PlaneCalibration, camera_pose_in_base
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig, TrackResult

try:  # on the bench (apt ROS); not installable in the development environment
    from tf2_msgs.msg import TFMessage
except ImportError:
    TFMessage = None


TRACKER_FIELDS = tuple(f.name for f, _ in field_info(TrackerConfig))


def _pick(cls: type, cfg: Any) -> Any:
    return from_mapping(cls, {f.name: getattr(cfg, f.name) for f, _ in field_info(cls)})


def _stamp(seconds: float):
    return Time(nanoseconds=int(round(seconds * 1e9))).to_msg()


def camera_transform(calibration: PlaneCalibration, parent: str = names.BASE_FRAME,
                     child: str = names.CAMERA_FRAME) -> TransformStamped | None:
    """The camera's pose in ``parent`` as a TransformStamped (None without intrinsics)."""
    pose = camera_pose_in_base(calibration)
    if pose is None:
        return None
    msg = TransformStamped()
    msg.header.frame_id, msg.child_frame_id = parent, child
    t = msg.transform.translation
    t.x, t.y, t.z = (float(v) for v in pose[:3, 3])
    q = msg.transform.rotation
    q.x, q.y, q.z, q.w = (float(v) for v in Rotation.from_matrix(pose[:3, :3]).as_quat())
    return msg


# what tf2_ros's static broadcaster offers: late subscribers get the last transform
STATIC_TF_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CameraNode(Node):
    """Camera tracking node (see module docs)."""

    def __init__(self, frame_source: FrameSource | None = None,
                 shape_source: Callable[[], Any] | None = None, **kwargs) -> None:
        super().__init__('camera_node',
                         namespace=kwargs.pop('namespace', names.DEFAULT_NAMESPACE), **kwargs)
        self.config = cfg = declare_config(self, CameraNodeConfig)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.problem = ''            # a configuration problem that stops tracking
        self.source = frame_source or self._make_source(shape_source)
        self._source_failed = bool(self.problem)
        self.calibration = self._load_calibration()
        self.tracker: BackboneTracker | None = None
        self._build_tracker()

        self.pub_tip = self.create_publisher(PointStamped, names.CAMERA_TIP,
                                             qos_profile_sensor_data)
        self.pub_backbone = self.create_publisher(Path, names.CAMERA_BACKBONE,
                                                  qos_profile_sensor_data)
        self.pub_error = self.create_publisher(Vector3Stamped, names.CAMERA_TIP_ERROR, 10)
        self.pub_debug = self.create_publisher(CompressedImage, names.CAMERA_DEBUG_IMAGE,
                                               qos_profile_sensor_data)
        self.create_subscription(PointStamped, names.MODEL_TIP, self._on_model_tip, 10)
        if isinstance(self.source, PushSource):
            self.create_subscription(Image, names.CAMERA_IMAGE, self._on_image,
                                     qos_profile_sensor_data)
        self.diagnostics = diag.DiagnosticsPublisher(self)
        self.pub_tf_static = None
        self.camera_transform: TransformStamped | None = None
        if cfg.publish_camera_transform:
            if TFMessage is None:
                self.get_logger().info(f'tf2_msgs is not installed: no {names.BASE_FRAME} -> '
                                       f'{names.CAMERA_FRAME} transform on {names.TF_STATIC}')
            else:
                self.pub_tf_static = self.create_publisher(TFMessage, names.TF_STATIC,
                                                           STATIC_TF_QOS)
        self._publish_camera_transform()

        self._predicted: tuple[np.ndarray, float] | None = None
        self.result: TrackResult | None = None
        self.processed = 0
        self.tracked = 0
        self.lost = 0
        self.published = 0
        self._times: list[float] = []
        self._proc_stamps: list[float] = []
        self._last_debug = 0.0
        self._last_frame_time = time.monotonic()
        self._started = time.monotonic()

        self._wake = self.create_guard_condition(self._process)
        self.grabber = FrameGrabber(self.source, cfg.reconnect_interval_s,
                                    on_frame=self._wake.trigger)
        self.create_timer(1.0, self._publish_diagnostics)
        self.grabber.start()

    # ------------------------------------------------------------------ setup
    def _make_source(self, shape_source: Callable[[], Any] | None) -> FrameSource:
        cfg = self.config
        sim_cfg = _pick(SimCameraConfig, cfg)
        try:
            return make_source(
                _pick(CameraSourceConfig, cfg),
                sim_camera=sim_camera_model(cfg.width, cfg.height, sim_cfg),
                sim_style=sim_style(sim_cfg, cfg.marker_color, cfg.manipulator_diameter_m,
                                    cfg.marker_diameter_m, cfg.marker_offset_m),
                shape_source=shape_source, sim_seed=cfg.sim_seed)
        except CameraError as exc:
            self.problem = str(exc)
            self.get_logger().error(self.problem)
            return PushSource('no source')

    def _load_calibration(self) -> PlaneCalibration | None:
        path = self.config.calibration_file
        if path:
            try:
                return PlaneCalibration.load(path)
            except ConfigError as exc:
                self.problem = f'calibration: {exc}'
        elif isinstance(self.source, SimulatedCamera):
            return PlaneCalibration.from_camera_model(self.source.camera)
        else:
            self.problem = ('no calibration: set calibration_file (write one with '
                            'camera_calibrate)')
        self.get_logger().error(self.problem)
        return None

    def _build_tracker(self) -> None:
        if self.calibration is None:
            self.tracker = None
            return
        self.tracker = BackboneTracker(self.calibration, _pick(TrackerConfig, self.config))

    def _retry_calibration(self) -> None:
        """A calibration file that could not be read at start is tried again."""
        if self.calibration is not None or self._source_failed \
                or not self.config.calibration_file:
            return
        try:
            self.calibration = PlaneCalibration.load(self.config.calibration_file)
        except ConfigError as exc:
            problem = f'calibration: {exc}'
            if problem != self.problem:
                self.problem = problem
                self.get_logger().error(problem)
            return
        self.problem = ''
        self.get_logger().info(f'calibration {self.config.calibration_file} loaded')
        self._build_tracker()
        self._publish_camera_transform()

    def _publish_camera_transform(self) -> None:
        if not self.config.publish_camera_transform or self.calibration is None:
            return
        self.camera_transform = camera_transform(self.calibration, self.config.frame_id)
        if self.camera_transform is None:
            self.get_logger().info('the calibration has no camera intrinsics: no '
                                   f'{names.CAMERA_FRAME} transform')
            return
        self.camera_transform.header.stamp = self.get_clock().now().to_msg()
        if self.pub_tf_static is not None:
            self.pub_tf_static.publish(TFMessage(transforms=[self.camera_transform]))

    def _validate(self, params):
        return validate_changes(CameraNodeConfig, params)

    def _apply(self, params) -> None:
        changes = {p.name: p.value for p in params if hasattr(self.config, p.name)}
        if not changes:
            return
        self.config = dataclasses.replace(self.config, **changes)
        if any(name in TRACKER_FIELDS for name in changes):
            self._build_tracker()

    # ------------------------------------------------------------------ inputs
    def _on_model_tip(self, msg: PointStamped) -> None:
        p = msg.point
        self._predicted = (np.array([p.x, p.y, p.z]), time.monotonic())

    def _on_image(self, msg: Image) -> None:
        try:
            image = image_from_fields(msg.encoding, msg.height, msg.width, msg.step, msg.data,
                                      bool(msg.is_bigendian))
        except CameraError as exc:
            self.source.reject(str(exc))
            self.get_logger().warning(str(exc), throttle_duration_sec=5.0)
            return
        stamp = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        self.source.push(image, stamp if stamp > 0 else None)

    # ------------------------------------------------------------------ per frame
    def _process(self) -> None:
        frame = self.grabber.take()
        if frame is None:
            return
        self._last_frame_time = time.monotonic()
        if self.tracker is None:
            self._maybe_debug(frame.image, None)
            return
        result = self.tracker.track(frame.image, frame.stamp_s)
        self.result = result
        self.processed += 1
        self._times.append(result.duration_s)
        self._proc_stamps.append(time.monotonic())
        del self._times[:-100], self._proc_stamps[:-100]
        if result.ok:
            self.tracked += 1
            self._publish(result, frame.stamp_s)
        else:
            self.lost += 1
        self._maybe_debug(frame.image, result)

    def _publish(self, result: TrackResult, stamp_s: float) -> None:
        stamp, frame_id = _stamp(stamp_s), self.config.frame_id
        tip = PointStamped()
        tip.header.stamp, tip.header.frame_id = stamp, frame_id
        tip.point.x, tip.point.y, tip.point.z = (float(v) for v in result.tip_m)
        self.pub_tip.publish(tip)
        self.published += 1
        if result.backbone_m is not None:
            path = Path()
            path.header = tip.header
            for p in result.backbone_m:
                pose = PoseStamped()
                pose.header = tip.header
                pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
                    float(v) for v in p)
                pose.pose.orientation.w = 1.0
                path.poses.append(pose)
            self.pub_backbone.publish(path)
        if self._predicted is not None:
            predicted, received = self._predicted
            if time.monotonic() - received <= self.config.prediction_timeout_s:
                err = Vector3Stamped()
                err.header = tip.header
                err.vector.x, err.vector.y, err.vector.z = (
                    float(v) for v in result.tip_m - predicted)
                self.pub_error.publish(err)

    def _maybe_debug(self, image: np.ndarray, result: TrackResult | None) -> None:
        cfg = self.config
        if not cfg.publish_debug_image:
            return
        now = time.monotonic()
        if now - self._last_debug < 1.0 / cfg.debug_image_rate_hz:
            return
        self._last_debug = now
        base = self.tracker.base_px if self.tracker is not None else None
        out = annotate(image, result, base, self.problem)
        ok, jpeg = cv2.imencode('.jpg', out, [cv2.IMWRITE_JPEG_QUALITY, cfg.debug_jpeg_quality])
        if not ok:
            return
        msg = CompressedImage(format='jpeg', data=jpeg.tobytes())
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.CAMERA_FRAME
        self.pub_debug.publish(msg)

    # ------------------------------------------------------------------ health
    def _rate(self) -> float:
        now = time.monotonic()
        recent = [s for s in self._proc_stamps if now - s < 2.0]
        if len(recent) < 2 or recent[-1] <= recent[0]:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0])

    def camera_status(self) -> DiagnosticStatus:
        g = self.grabber
        values = {'source': self.source.name, 'frames': g.captured, 'dropped_frames': g.dropped,
                  'capture_rate_hz': f'{g.rate_hz():.1f}', 'errors': g.errors}
        values.update(self.source.info())
        warnings = self.source.warnings
        if warnings:
            values['mode_mismatch'] = '; '.join(warnings)
        name = self.diagnostics.name('camera')
        silent = time.monotonic() - max(self._last_frame_time, self._started)
        if g.finished:
            return diag.status(name, diag.WARN, g.last_error or 'replay finished', values=values)
        if not g.opened:
            return diag.status(name, diag.ERROR, g.last_error or 'camera not open',
                               values=values)
        if silent > self.config.no_frame_timeout_s:
            return diag.status(name, diag.ERROR, f'no frame for {silent:.1f} s', values=values)
        if warnings:
            return diag.status(name, diag.WARN, 'camera mode differs from the request: '
                               + '; '.join(warnings), values=values)
        return diag.status(name, diag.OK, f'{g.rate_hz():.1f} frames/s', values=values)

    def tracking_status(self) -> DiagnosticStatus:
        name = self.diagnostics.name('tracking')
        times = self._times
        values = {'frames_processed': self.processed, 'frames_tracked': self.tracked,
                  'frames_lost': self.lost, 'processing_rate_hz': f'{self._rate():.1f}',
                  'tracking_ms_mean': f'{1000 * float(np.mean(times)) if times else 0.0:.2f}'}
        if self.problem:
            return diag.status(name, diag.ERROR, self.problem, values=values)
        others = self.count_publishers(names.CAMERA_TIP) - 1
        if others > 0:
            # two camera nodes on one topic: a subscriber would take their tips as one track
            values['other_tip_publishers'] = others
            return diag.status(name, diag.WARN, f'{others} other node(s) publish '
                               f'{names.CAMERA_TIP}: their tips mix with these', values=values)
        res = self.result
        if res is None:
            return diag.status(name, diag.WARN, 'no frame tracked yet', values=values)
        values['state'] = res.state
        values['confidence'] = f'{res.confidence:.2f}'
        if res.factors:
            values['confidence_limited_by'] = min(res.factors, key=res.factors.get)
        if res.ok:
            values.update(tip_x_m=f'{res.tip_m[0]:.5f}', tip_z_m=f'{res.tip_m[2]:.5f}',
                          marker=res.used_marker, bridged_m=f'{res.bridged_m:.4f}')
            if res.length_m is not None:
                values['backbone_length_m'] = f'{res.length_m:.5f}'
            return diag.status(name, diag.OK, 'tracking', values=values)
        values['reason'] = res.reason
        return diag.status(name, diag.WARN, f'{res.state}: {res.reason}', values=values)

    def _publish_diagnostics(self) -> None:
        self._retry_calibration()
        self.diagnostics.publish([self.camera_status(), self.tracking_status()])

    # ------------------------------------------------------------------ cleanup
    def shutdown(self) -> None:
        """Stop capturing and release the camera (safe to call twice)."""
        self.grabber.stop()

    def destroy_node(self) -> None:
        self.shutdown()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    quiet_opencv()
    return run_node('camera_node', CameraNode, args)



if __name__ == '__main__':
    sys.exit(main())

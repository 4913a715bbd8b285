"""model_node: the static model fed by the measured cable tensions; publishes the shape.

It solves the model when a tension sample (or a tip wrench) arrives, warm-started from the
previous solution, and publishes the predicted tip first, then the joint frames, backbone,
markers, joint angles, the URDF's joint states (model/joint_states, for
robot_state_publisher) and peak strain. A failed solve is reported at ERROR on /diagnostics
and the node keeps running; predicted strain near the limit is WARN, past it ERROR.

Latency: there is no solve timer (a 200 Hz one added 2.5 ms on average). The tension
subscription keeps only the newest sample (depth 1), so samples that arrive while a solve
runs are replaced by the latest one. ``max_rate_hz`` only drops samples: one that arrives
sooner than 1/max_rate_hz after the last solve started is held, replaced by any newer one,
and the held one is solved when the interval is over, so the last tension is never lost.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point, PointStamped, Pose, PoseArray, PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from scan_ros import names
from scan_ros.config import setting
from scan_ros.model import ScanModel, Shape, SolveError, load_parameters
from scan_ros.model.urdf import joint_names, joint_positions
from scan_ros.nodes import diagnostics as diag
from scan_ros.nodes.parameters import declare_config
from scan_ros.nodes.runner import run_node


@dataclass
class ModelNodeConfig:
    model_file: str = setting('', 'manipulator geometry/material YAML; empty = the shipped '
                              'config/scan_manipulator.yaml', read_only=True)
    youngs_modulus_pa: float = setting(0.0, "Young's modulus [Pa]; > 0 overrides the model file",
                                       low=0.0, high=3e11, read_only=True)
    friction_coefficient: float = setting(-1.0, 'knot friction; >= 0 overrides the model file',
                                          low=-1.0, high=0.99, read_only=True)
    cable_radius_m: float = setting(0.0, 'cable distance from the axis [m]; > 0 overrides the file',
                                    low=0.0, high=0.01, read_only=True)
    frame_id: str = setting(names.BASE_FRAME, 'frame of every output', read_only=True)
    strain_warn_fraction: float = setting(0.8, 'WARN when the peak strain passes this fraction '
                                          'of the limit', low=0.0, high=1.0)
    max_rate_hz: float = setting(200.0, 'solve at most this often [Hz]: a sample that arrives '
                                 'sooner after the last solve is held until the interval has '
                                 'passed (a newer one replaces it); one that is due is solved '
                                 'at once', low=1.0, high=2000.0, read_only=True)
    sliding_deadband_n: float = setting(0.02, 'tension change that flips the friction direction '
                                        '(pulling vs releasing) [N]', low=0.0, high=1.0)


def frame_pose(frame) -> Pose:
    """geometry_msgs/Pose of a 4x4 rotation-about-y frame."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in frame[:3, 3])
    angle = math.atan2(frame[0, 2], frame[0, 0])  # rotation about +y
    pose.orientation.y = math.sin(angle / 2)
    pose.orientation.w = math.cos(angle / 2)
    return pose


class ModelNode(Node):
    """Runs the SCAN static model on the measured tensions (see module docs)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('model_node', namespace=kwargs.pop('namespace', names.DEFAULT_NAMESPACE),
                         **kwargs)
        self.config = declare_config(self, ModelNodeConfig)
        params = load_parameters(self.config.model_file or None)
        overrides = {}
        if self.config.youngs_modulus_pa > 0:
            overrides['youngs_modulus_pa'] = self.config.youngs_modulus_pa
        if self.config.friction_coefficient >= 0:
            overrides['friction_coefficient'] = self.config.friction_coefficient
        if self.config.cable_radius_m > 0:
            overrides['cable_radius_m'] = self.config.cable_radius_m
        self.model = ScanModel(params.replace(**overrides) if overrides else params)
        self.strain_limit = self.model.params.strain_limit
        self.add_on_set_parameters_callback(self._on_set)

        self._tensions = {name: 0.0 for name in names.CABLE_NAMES}
        self._sliding = {name: 1.0 for name in names.CABLE_NAMES}
        self._last_solved = dict(self._tensions)
        self._tip_force = (0.0, 0.0, 0.0)
        self._tip_moment = 0.0
        self._pending = False
        self._stamp = None
        self._shape: Shape | None = None
        self.solves = 0
        self.failures = 0
        self.held = 0            # samples held back by max_rate_hz (solved later or replaced)
        self.last_error = ''
        self.last_solve_ms = 0.0
        self._interval_s = 1.0 / self.config.max_rate_hz
        self._last_start = -math.inf

        # sensor data, but only the newest sample: one that arrives during a solve replaces
        # the older ones still queued
        newest_only = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                 reliability=ReliabilityPolicy.BEST_EFFORT)
        self.create_subscription(JointState, names.TENSION, self._on_tension, newest_only)
        self.create_subscription(WrenchStamped, names.MODEL_TIP_WRENCH, self._on_wrench, 10)
        self.pub_tip = self.create_publisher(PointStamped, names.MODEL_TIP, 10)
        self.pub_frames = self.create_publisher(PoseArray, names.MODEL_FRAMES, 10)
        self.pub_path = self.create_publisher(Path, names.MODEL_PATH, 10)
        self.pub_markers = self.create_publisher(MarkerArray, names.MODEL_MARKERS, 10)
        self.pub_angles = self.create_publisher(JointState, names.MODEL_JOINT_ANGLES, 10)
        self.pub_joint_states = self.create_publisher(JointState, names.MODEL_JOINT_STATES, 10)
        self._urdf_joints = joint_names(self.model.n)
        self.pub_strain = self.create_publisher(Float64MultiArray, names.MODEL_STRAIN, 10)
        self.diagnostics = diag.DiagnosticsPublisher(self)
        # solves a held sample once max_rate_hz allows; armed only while one is held
        self._catch_up = self.create_timer(self._interval_s, self._on_catch_up)
        self._catch_up.cancel()
        self.create_timer(1.0, self._publish_diagnostics)

    # ------------------------------------------------------------------ inputs
    def _on_set(self, params):
        from scan_ros.nodes.parameters import validate_changes
        return validate_changes(ModelNodeConfig, params)

    def _on_tension(self, msg: JointState) -> None:
        for name, value in zip(msg.name, msg.effort, strict=False):
            if name not in self._tensions:
                continue
            if not math.isfinite(value):
                self.last_error = f'non-finite tension on {name}'
                continue
            value = max(0.0, float(value))   # a slack cable pushes nothing
            change = value - self._last_solved[name]
            if abs(change) > self.get_parameter('sliding_deadband_n').value:
                self._sliding[name] = 1.0 if change > 0 else -1.0
            self._tensions[name] = value
        self._stamp = msg.header.stamp
        self._request_solve()

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f = msg.wrench.force
        self._tip_force = (f.x, f.y, f.z)
        self._tip_moment = msg.wrench.torque.y
        self._request_solve()

    # ------------------------------------------------------------------ solve
    def _request_solve(self) -> None:
        """Solve now, or hold the sample until max_rate_hz allows (see module docs)."""
        self._pending = True
        wait = self._last_start + self._interval_s - time.monotonic()
        if wait <= 0.0:
            self._solve_pending()
            return
        self.held += 1
        if self._catch_up.is_canceled():
            self._catch_up.timer_period_ns = max(1, int(wait * 1e9))
            self._catch_up.reset()

    def _on_catch_up(self) -> None:
        self._catch_up.cancel()
        self._solve_pending()

    def _solve_pending(self) -> None:
        if not self._pending:
            return
        self._pending = False
        a, b = (self._tensions[n] for n in names.CABLE_NAMES)
        self._last_start = time.monotonic()
        start = time.perf_counter()
        try:
            shape = self.model.solve(
                a, b, tip_force_n=self._tip_force, tip_moment_nm=self._tip_moment,
                sliding=[self._sliding[n] for n in names.CABLE_NAMES], initial=self._shape)
        except SolveError as exc:
            self.failures += 1
            self.last_error = str(exc)
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            self._shape = None   # restart cold next time
            return
        self.last_solve_ms = (time.perf_counter() - start) * 1e3
        self.solves += 1
        self.last_error = ''
        self._last_solved = dict(self._tensions)
        self._shape = shape
        self.publish_shape(shape)

    def publish_shape(self, shape: Shape) -> None:
        stamp = self._stamp if self._stamp is not None else self.get_clock().now().to_msg()
        frame = self.config.frame_id
        tip = PointStamped()              # first: the tip is what a control loop waits for
        tip.header.stamp, tip.header.frame_id = stamp, frame
        tip.point.x, tip.point.y, tip.point.z = (float(v) for v in shape.tip_position_m)
        self.pub_tip.publish(tip)
        poses = [frame_pose(f) for f in shape.frames]
        frames = PoseArray(poses=poses)
        frames.header.stamp, frames.header.frame_id = stamp, frame
        self.pub_frames.publish(frames)
        path = Path()
        path.header = frames.header
        for pose in poses:
            ps = PoseStamped(pose=pose)
            ps.header = frames.header
            path.poses.append(ps)
        self.pub_path.publish(path)
        angles = JointState(name=[f'joint_{i + 1:02d}' for i in range(self.model.n)],
                            position=[float(v) for v in shape.joint_angles_rad])
        angles.header = frames.header
        self.pub_angles.publish(angles)
        states = JointState(name=self._urdf_joints, position=joint_positions(shape))
        states.header = frames.header
        self.pub_joint_states.publish(states)
        strain = Float64MultiArray(data=[float(v) for v in shape.peak_strain])
        strain.layout.dim = [MultiArrayDimension(label='joint', size=self.model.n, stride=1)]
        self.pub_strain.publish(strain)
        self.pub_markers.publish(self._markers(shape, frames.header))

    def _markers(self, shape: Shape, header) -> MarkerArray:
        line = Marker(ns='scan_model', id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        line.header = header
        line.scale.x = 0.0032
        line.pose.orientation.w = 1.0
        line.color = ColorRGBA(r=0.2, g=0.6, b=1.0, a=0.8)
        disks = Marker(ns='scan_model', id=1, type=Marker.SPHERE_LIST, action=Marker.ADD)
        disks.header = header
        disks.scale.x = disks.scale.y = disks.scale.z = 0.0036
        disks.pose.orientation.w = 1.0
        for i, position in enumerate(shape.positions_m):
            p = Point(x=float(position[0]), y=float(position[1]), z=float(position[2]))
            line.points.append(p)
            if i == 0:
                continue
            disks.points.append(p)
            level = min(1.0, float(shape.peak_strain[i - 1]) / self.strain_limit)
            disks.colors.append(ColorRGBA(r=level, g=1.0 - level, b=0.2, a=1.0))
        return MarkerArray(markers=[line, disks])

    # ------------------------------------------------------------------ health
    def health(self) -> DiagnosticStatus:
        warn_at = self.get_parameter('strain_warn_fraction').value * self.strain_limit
        values = {'solves': self.solves, 'failures': self.failures, 'held': self.held,
                  'last_solve_ms': f'{self.last_solve_ms:.3f}',
                  'strain_limit': self.strain_limit}
        if self.last_error:
            return diag.status(self.diagnostics.name('model'), diag.ERROR,
                               f'solve failed: {self.last_error}', values=values)
        if self._shape is None:
            return diag.status(self.diagnostics.name('model'), diag.OK, 'waiting for tensions',
                               values=values)
        strain = self._shape.max_peak_strain
        values.update(peak_strain=f'{strain:.5f}',
                      bending_angle_rad=f'{self._shape.bending_angle_rad:.4f}')
        if strain > self.strain_limit:
            level, text = diag.ERROR, f'predicted strain {strain:.2%} over the limit'
        elif strain > warn_at:
            level, text = diag.WARN, f'predicted strain {strain:.2%} near the limit'
        else:
            level, text = diag.OK, f'peak strain {strain:.2%}'
        return diag.status(self.diagnostics.name('model'), level, text, values=values)

    def _publish_diagnostics(self) -> None:
        self.diagnostics.publish([self.health()])


def main(args: list[str] | None = None) -> int:
    return run_node('model_node', ModelNode, args)



if __name__ == '__main__':
    sys.exit(main())

"""model_node end to end in-process: tensions in, shape and diagnostics out."""

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from scan_ros import names
from scan_ros.config import config_path
from scan_ros.model import ScanModel
from scan_ros.model.urdf import joint_names
from scan_ros.nodes.model_node import ModelNode


class Probe(Node):
    def __init__(self, context):
        super().__init__('probe', namespace=names.DEFAULT_NAMESPACE, context=context)
        self.got = {k: [] for k in ('tip', 'frames', 'path', 'markers', 'angles', 'states',
                                    'strain', 'diag')}
        for key, kind, topic in (('tip', PointStamped, names.MODEL_TIP),
                                 ('frames', PoseArray, names.MODEL_FRAMES),
                                 ('path', Path, names.MODEL_PATH),
                                 ('markers', MarkerArray, names.MODEL_MARKERS),
                                 ('angles', JointState, names.MODEL_JOINT_ANGLES),
                                 ('states', JointState, names.MODEL_JOINT_STATES),
                                 ('strain', Float64MultiArray, names.MODEL_STRAIN),
                                 ('diag', DiagnosticArray, names.DIAGNOSTICS)):
            self.create_subscription(kind, topic, self.got[key].append, 10)
        self.tension = self.create_publisher(JointState, names.TENSION, qos_profile_sensor_data)

    def send(self, a, b=0.0):
        msg = JointState(name=list(names.CABLE_NAMES), effort=[a, b])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.tension.publish(msg)

    def model_status(self):
        for array in reversed(self.got['diag']):
            for status in array.status:
                if status.name == 'model_node: model':
                    return status
        return None


def level_is(probe, level) -> bool:
    status = probe.model_status()
    return status is not None and status.level == level


def make(ros_context, overrides=()):
    node = ModelNode(context=ros_context, parameter_overrides=list(overrides))
    probe = Probe(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    return node, probe, ex


def test_publishes_shape_for_each_sample(ros_context, spin):
    node, probe, ex = make(ros_context)
    assert spin(ex, lambda: probe.count_publishers(names.TENSION) > 0, 2.0)
    spin(ex, lambda: node.count_subscribers(names.MODEL_TIP) > 0, 2.0)
    probe.send(7.0)
    assert spin(ex, lambda: probe.got['tip'] and probe.got['strain'] and probe.got['markers'], 5)
    tip = probe.got['tip'][-1]
    assert tip.header.frame_id == names.BASE_FRAME
    assert tip.point.x > 0.02 and tip.point.z < 0.01
    frames = probe.got['frames'][-1]
    assert len(frames.poses) == 20 and len(probe.got['path'][-1].poses) == 20
    angles = probe.got['angles'][-1]
    assert abs(math.degrees(sum(angles.position)) - 172) < 10
    assert len(probe.got['strain'][-1].data) == 19
    # the URDF's joint states: shifts and bend of every joint, the bends as joint_angles
    assert spin(ex, lambda: probe.got['states'], 2.0)
    states = probe.got['states'][-1]
    assert list(states.name) == joint_names(19) and states.header.frame_id == names.BASE_FRAME
    bends = dict(zip(states.name, states.position, strict=True))
    assert [bends[name] for name in angles.name] == pytest.approx(list(angles.position))
    assert 0 < max(abs(bends[f'joint_{j:02d}_shift_x']) for j in range(1, 20)) < 1e-3
    # the last pose is the tip, oriented by the total bending angle about y
    q = frames.poses[-1].orientation
    assert 2 * math.atan2(q.y, q.w) == pytest.approx(sum(angles.position), abs=1e-9)
    assert spin(ex, lambda: level_is(probe, DiagnosticStatus.OK), 3.0)
    node.destroy_node()


def test_strain_warn_error_and_failed_solve(ros_context, spin, tmp_path):
    text = config_path('scan_manipulator.yaml').read_text()
    low = tmp_path / 'low_limit.yaml'
    low.write_text(text.replace('strain_limit: 0.05', 'strain_limit: 0.01'))
    node, probe, ex = make(ros_context, [Parameter('model_file', value=str(low))])
    spin(ex, lambda: node.count_subscribers(names.MODEL_TIP) > 0, 2.0)
    probe.send(3.0)   # about 0.85 % strain: WARN (over 80 % of the 1 % limit)
    assert spin(ex, lambda: level_is(probe, DiagnosticStatus.WARN), 4)
    probe.send(6.0)   # about 1.8 %: ERROR
    assert spin(ex, lambda: level_is(probe, DiagnosticStatus.ERROR)
                and 'over the limit' in probe.model_status().message, 4)
    probe.send(1e6)    # cannot be solved: ERROR, node alive
    assert spin(ex, lambda: node.failures > 0, 4)
    assert spin(ex, lambda: 'solve failed' in probe.model_status().message, 3)
    count = len(probe.got['tip'])
    probe.send(0.5)
    assert spin(ex, lambda: len(probe.got['tip']) > count, 4)
    assert spin(ex, lambda: probe.model_status().level == DiagnosticStatus.OK, 3)
    node.destroy_node()


def test_parameters_have_ranges(ros_context):
    node = ModelNode(context=ros_context)
    desc = node.describe_parameter('strain_warn_fraction')
    assert desc.floating_point_range and desc.floating_point_range[0].to_value == 1.0
    result = node.set_parameters([Parameter('strain_warn_fraction', value=3.0)])[0]
    assert not result.successful
    node.destroy_node()


def tension_msg(a, b=0.0):
    return JointState(name=list(names.CABLE_NAMES), effort=[a, b])


def test_solves_on_arrival_not_on_a_timer(ros_context, spin):
    """The sample's own callback solves and publishes the tip (no timer in between)."""
    node, probe, ex = make(ros_context)
    assert spin(ex, lambda: node.count_subscribers(names.MODEL_TIP) > 0 and
                probe.count_publishers(names.TENSION) > 0, 3.0)
    node._on_tension(tension_msg(3.0))          # as the executor would call it
    assert node.solves == 1 and node._shape is not None
    assert node._shape.bending_angle_rad > 1.0
    node.destroy_node()


def test_max_rate_holds_samples_and_solves_the_newest_later(ros_context, spin):
    node, probe, ex = make(ros_context, [Parameter('max_rate_hz', value=1.0)])
    assert spin(ex, lambda: node.count_subscribers(names.MODEL_TIP) > 0, 3.0)
    node._on_tension(tension_msg(1.0))
    assert node.solves == 1
    node._on_tension(tension_msg(2.0))          # within the 1 s interval: held ...
    node._on_tension(tension_msg(3.0))          # ... and replaced by the newer one
    assert node.solves == 1 and node.held == 2
    # the held sample is not lost: solved once the interval is over, the newest one
    assert spin(ex, lambda: node.solves == 2, 10.0)
    newest = ScanModel(node.model.params).solve(3.0)
    assert node._shape.bending_angle_rad == pytest.approx(newest.bending_angle_rad, abs=1e-5)
    ex.spin_once(timeout_sec=1.5)
    assert node.solves == 2                      # nothing else was pending
    node.destroy_node()


def test_samples_queued_during_a_solve_are_replaced_by_the_newest(ros_context, spin):
    """Keep-last-1: a burst that arrives while the node is busy is one solve of the last."""
    node, probe, ex = make(ros_context)
    assert spin(ex, lambda: node.count_publishers(names.MODEL_TIP) > 0 and
                probe.count_publishers(names.TENSION) > 0 and
                node.count_publishers(names.TENSION) > 0, 3.0)
    assert spin(ex, lambda: probe.count_subscribers(names.TENSION) > 0, 3.0)
    for value in (1.0, 1.5, 2.0, 2.5, 3.0):     # the executor is not spinning: node busy
        probe.send(value)
    time.sleep(0.5)                              # all delivered to the reader's history
    assert spin(ex, lambda: node.solves >= 1, 5.0)
    for _ in range(20):
        ex.spin_once(timeout_sec=0.02)
    assert node.solves == 1 and node.held == 0  # one sample taken: no older one queued
    assert node._tensions['cable_a'] == 3.0
    node.destroy_node()

"""shape_controller_node in-process: goals in, tension setpoints, status and diagnostics out.

The probe closes the loop as a stand-in rig: the measured tensions are the last setpoints
(an ideal tension loop), and the tracked tip is where a manipulator 8 % more compliant
than the node's model would be (its own tabulated shapes, angles x1.08), so the node's
feedback has something to correct.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from scan_ros import names
from scan_ros.control.shape_map import LOADING
from scan_ros.nodes.shape_controller_node import ShapeControllerNode

DEG = math.pi / 180
COMPLIANCE = 1.08          # the probe's manipulator bends this much more than the model


class RigProbe(Node):
    """Publishes tensions (= the setpoints) and the tip of a more compliant manipulator."""

    def __init__(self, context, shape_map):
        super().__init__('shape_probe', namespace=names.DEFAULT_NAMESPACE, context=context)
        self.map = shape_map
        self.tensions = {name: 0.0 for name in names.CABLE_NAMES}
        self.setpoints: list[dict[str, float]] = []
        self.status: list[dict] = []
        self.diag: list[DiagnosticStatus] = []
        self.camera_on = True
        self.create_subscription(JointState, names.TENSION_SETPOINT, self._on_setpoint, 10)
        self.create_subscription(String, names.SHAPE_STATUS,
                                 lambda m: self.status.append(json.loads(m.data)), 10)
        self.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diag, 10)
        self.goal = self.create_publisher(Float64, names.BENDING_GOAL, 10)
        self._tension = self.create_publisher(JointState, names.TENSION,
                                              qos_profile_sensor_data)
        self._tip = self.create_publisher(PointStamped, names.CAMERA_TIP,
                                          qos_profile_sensor_data)
        self.create_timer(0.02, self._publish_tension)
        self.create_timer(0.05, self._publish_tip)

    def _on_setpoint(self, msg: JointState) -> None:
        values = dict(zip(msg.name, msg.effort, strict=True))
        self.setpoints.append(values)
        self.tensions.update(values)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diag += [s for s in msg.status if s.name == 'shape_controller_node: control']

    def angle(self) -> float:
        u = self.tensions['cable_a'] - self.tensions['cable_b']
        return COMPLIANCE * self.map.angle_for_u(u, LOADING)

    def _publish_tension(self) -> None:
        msg = JointState(name=list(names.CABLE_NAMES),
                         effort=[float(self.tensions[c]) for c in names.CABLE_NAMES])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._tension.publish(msg)

    def _publish_tip(self) -> None:
        if not self.camera_on:
            return
        x, z = self.map.tip_for_angle(self.angle(), LOADING)
        msg = PointStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.BASE_FRAME
        msg.point.x, msg.point.z = float(x), float(z)
        self._tip.publish(msg)

    def send_goal(self, angle_rad: float) -> None:
        self.goal.publish(Float64(data=float(angle_rad)))

    def last(self) -> dict:
        return self.status[-1] if self.status else {}


@pytest.fixture
def rig(ros_context):
    node = ShapeControllerNode(context=ros_context, parameter_overrides=[
        Parameter('rate_hz', value=50.0), Parameter('estimate', value=False)])
    probe = RigProbe(ros_context, node.nominal_map)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    yield node, probe, ex
    node.shutdown()
    ex.shutdown()
    node.destroy_node()
    probe.destroy_node()


def connected(node, probe):
    return (probe.count_subscribers(names.BENDING_GOAL) > 0
            and node.count_subscribers(names.TENSION_SETPOINT) > 0
            and probe.count_subscribers(names.SHAPE_STATUS) > 0)


def test_a_bending_goal_gives_tension_setpoints_within_the_limits_and_closes_the_loop(
        rig, spin):
    node, probe, ex = rig
    assert spin(ex, lambda: connected(node, probe), 5.0)
    spin(ex, lambda: False, 0.3)
    assert not probe.setpoints                       # idle: nothing is sent
    probe.send_goal(60 * DEG)
    assert spin(ex, lambda: probe.last().get('settled') and
                probe.last().get('mode') == 'closed_loop', 30.0), probe.last()
    limit = node.config.max_tension_n
    values = [v for sp in probe.setpoints for v in sp.values()]
    assert values and all(0.0 <= v < limit for v in values)
    assert set(probe.setpoints[-1]) == set(names.CABLE_NAMES)
    assert probe.setpoints[-1]['cable_a'] > 0.5 and probe.setpoints[-1]['cable_b'] == 0.0
    status = probe.last()
    assert status['goal_rad'] == pytest.approx(60 * DEG)
    # the feedback took out the probe's 8 % extra bend: the model alone would be ~5 deg over
    assert abs(probe.angle() - 60 * DEG) < 0.5 * DEG
    assert abs(COMPLIANCE * 60 * DEG - 60 * DEG) > 4 * DEG
    assert spin(ex, lambda: probe.diag and probe.diag[-1].level == DiagnosticStatus.OK, 5.0)
    assert {kv.key for kv in probe.diag[-1].values} >= {'mode', 'goal_rad', 'error_rad',
                                                        'saturated', 'setpoints_n'}


def test_without_a_tracked_tip_it_is_feedforward_only_and_says_so(rig, spin):
    node, probe, ex = rig
    probe.camera_on = False
    assert spin(ex, lambda: connected(node, probe), 5.0)
    probe.send_goal(45 * DEG)
    assert spin(ex, lambda: probe.last().get('settled'), 30.0), probe.last()
    status = probe.last()
    assert status['mode'] == 'feedforward' and 'no tracked tip' in status['message']
    assert probe.setpoints and probe.setpoints[-1]['cable_a'] > 0.3
    # the model alone: the probe's manipulator ends its 8 % further
    assert probe.angle() == pytest.approx(COMPLIANCE * 45 * DEG, abs=0.5 * DEG)
    assert spin(ex, lambda: probe.diag and 'no tracked tip' in probe.diag[-1].message, 5.0)
    assert probe.diag[-1].level == DiagnosticStatus.WARN
    mode = {kv.key: kv.value for kv in probe.diag[-1].values}['mode']
    assert mode == 'feedforward'


def test_a_camera_lost_during_a_move_holds_the_setpoint(rig, spin):
    node, probe, ex = rig
    assert spin(ex, lambda: connected(node, probe), 5.0)
    probe.send_goal(20 * DEG)
    assert spin(ex, lambda: probe.last().get('settled'), 30.0), probe.last()
    probe.send_goal(120 * DEG)                   # a 100 deg move at 1 rad/s: ~2 s
    assert spin(ex, lambda: probe.last().get('reference_rad', 0) > 40 * DEG, 10.0)
    probe.camera_on = False
    assert spin(ex, lambda: probe.last().get('mode') == 'holding', 5.0), probe.last()
    assert 'camera lost' in probe.last()['message']
    held = dict(node.controller.setpoints_n)
    count = len(probe.setpoints)
    spin(ex, lambda: False, 1.5)
    assert probe.last()['mode'] == 'holding'
    later = probe.setpoints[count:]
    assert later, 'the held setpoint is sent again (refresh)'
    assert all(sp == pytest.approx(held, abs=1e-12) for sp in later)
    assert probe.last()['reference_rad'] < 110 * DEG          # the move waits
    assert spin(ex, lambda: probe.diag and probe.diag[-1].level == DiagnosticStatus.WARN, 3.0)
    probe.camera_on = True                                      # back: the move goes on
    assert spin(ex, lambda: probe.last().get('settled') and
                probe.last().get('mode') == 'closed_loop', 30.0), probe.last()
    assert abs(probe.angle() - 120 * DEG) < 0.5 * DEG


def test_an_unreachable_goal_is_refused_with_the_reason_and_the_goal_kept(rig, spin):
    node, probe, ex = rig
    assert spin(ex, lambda: connected(node, probe), 5.0)
    probe.send_goal(30 * DEG)
    assert spin(ex, lambda: probe.last().get('goal_rad') is not None, 10.0)
    probe.send_goal(300 * DEG)
    assert spin(ex, lambda: probe.last().get('refused_reason') == 'tension_limit', 10.0)
    status = probe.last()
    assert 'tension limit' in status['refused']
    assert status['goal_rad'] == pytest.approx(30 * DEG)      # kept, not clipped
    assert node.refusals == 1
    probe.send_goal(math.nan)
    assert spin(ex, lambda: probe.last().get('refused_reason') == 'invalid', 10.0)
    assert spin(ex, lambda: probe.diag and 'refused' in probe.diag[-1].message, 5.0)
    assert probe.diag[-1].level == DiagnosticStatus.WARN
    assert spin(ex, lambda: probe.last().get('settled'), 30.0)
    values = [v for sp in probe.setpoints for v in sp.values()]
    assert max(values) < node.config.max_tension_n
    assert abs(probe.angle() - 30 * DEG) < 0.5 * DEG


def test_the_feedback_switch_and_stop_services(rig, spin):
    from std_srvs.srv import SetBool, Trigger
    node, probe, ex = rig
    feedback = probe.create_client(SetBool, names.SHAPE_FEEDBACK)
    stop = probe.create_client(Trigger, names.SHAPE_STOP)
    assert spin(ex, lambda: feedback.service_is_ready() and stop.service_is_ready(), 5.0)
    future = feedback.call_async(SetBool.Request(data=False))
    assert spin(ex, future.done, 5.0) and future.result().success
    probe.send_goal(40 * DEG)
    assert spin(ex, lambda: probe.last().get('settled'), 30.0)
    assert 'feedback switched off' in probe.last()['message']
    future = stop.call_async(Trigger.Request())
    assert spin(ex, future.done, 5.0) and future.result().success
    count = len(probe.setpoints)
    spin(ex, lambda: False, 0.8)
    assert len(probe.setpoints) == count and probe.last()['mode'] == 'idle'


def test_a_bad_parameter_is_one_line_and_exit_2(tmp_path):
    for arg, expected in (('rate_hz:=0.0', 'rate_hz'),
                          ('pretension_n:=2.0', 'pretension_n')):
        extra = ['-p', 'max_tension_n:=1.5'] if arg.startswith('pretension') else []
        proc = subprocess.run(
            [sys.executable, '-m', 'scan_ros.nodes.shape_controller_node', '--ros-args',
             '-p', arg, *extra], capture_output=True, text=True, timeout=60)
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2, proc.stderr
        assert len(lines) == 1 and lines[0].startswith('shape_controller_node: error:'), \
            proc.stderr
        assert expected in lines[0]

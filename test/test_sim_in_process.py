"""servo_node and tension_node in one process on the sim backends, sharing one world."""

from __future__ import annotations

from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from scan_ros import names
from scan_ros.hardware.sim.backends import SimServoBus, SimTensionSensor
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.world import SimulatedRig, set_shared_rig
from scan_ros.nodes.servo_node import ServoNode
from scan_ros.nodes.tension_node import TensionNode


def test_tension_setpoint_is_reached_through_both_nodes(ros_context, spin):
    rig = SimulatedRig(SimRigConfig(cable_slack_m=[0.0, 0.02]))
    set_shared_rig(rig)
    sim = [Parameter('backend', value='sim')]
    servo = ServoNode(bus=SimServoBus(), context=ros_context, parameter_overrides=sim)
    tension = TensionNode(sensor=SimTensionSensor(), context=ros_context,
                          parameter_overrides=sim)
    probe = Node('probe', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
    seen: dict[str, float] = {}
    probe.create_subscription(JointState, names.TENSION,
                              lambda m: seen.update(zip(m.name, m.effort, strict=False)),
                              qos_profile_sensor_data)
    setpoint = probe.create_publisher(JointState, names.TENSION_SETPOINT, 10)
    torque = probe.create_client(SetBool, names.SERVO_TORQUE)
    executor = MultiThreadedExecutor(num_threads=3, context=ros_context)
    for node in (servo, tension, probe):
        executor.add_node(node)
    try:
        assert servo.bus.rig is tension.sensor.rig is rig
        assert spin(executor, lambda: 'cable_a' in seen, 10.0)
        assert torque.wait_for_service(timeout_sec=5.0)
        future = torque.call_async(SetBool.Request(data=True))
        assert spin(executor, future.done, 5.0) and future.result().success
        assert spin(executor, lambda: setpoint.get_subscription_count() > 0, 5.0)
        setpoint.publish(JointState(name=['cable_a'], effort=[2.0]))
        assert spin(executor, lambda: abs(seen['cable_a'] - 2.0) < 0.03, 10.0), seen
        spin(executor, lambda: False, 1.0)               # and it holds there
        assert abs(rig.tension_n('cable_a') - 2.0) < 0.05
        assert abs(seen['cable_a'] - 2.0) < 0.05
        assert rig.shape().tip_position_m[0] > 0.005   # the world bent toward +x
    finally:
        executor.shutdown()
        servo.destroy_node()
        tension.destroy_node()
        probe.destroy_node()
        set_shared_rig(None)
    assert not rig.torque_enabled(1)                    # torque off when servo_node goes

"""sim_rig_node applies the stage's tip wrench to the simulated rig and reports it."""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sim_fakes import FakeModel

from scan_ros import names
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig
from scan_ros.nodes.sim_rig_node import SimRigNode


def wrench(fx: float, frame: str = names.BASE_FRAME) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.frame_id = frame
    msg.wrench.force.x = fx
    return msg


def test_tip_wrench_moves_the_rig_tip_and_bad_ones_are_refused(ros_context, spin):
    rig = SimulatedRig(SimRigConfig(cable_slack_m=[0.02, 0.02]), model=FakeModel(),
                       clock=ManualClock())
    node = SimRigNode(rig=rig, context=ros_context)
    peer = Node('peer', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
    pub = peer.create_publisher(WrenchStamped, names.SIM_TIP_WRENCH, 10)
    diagnostics = []
    peer.create_subscription(DiagnosticArray, names.DIAGNOSTICS,
                             lambda m: diagnostics.extend(m.status), 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        assert spin(executor, lambda: pub.get_subscription_count() > 0, 5.0)
        pub.publish(wrench(0.05))
        assert spin(executor, lambda: rig.tip_force_n[0] == 0.05, 5.0)
        assert rig.shape().tip_position_m[0] > 1e-4
        pub.publish(wrench(0.3, frame='camera'))
        pub.publish(wrench(5.0))
        assert spin(executor, lambda: node.refused == 2, 5.0)
        assert np.allclose(rig.tip_force_n, [0.05, 0.0, 0.0])
        assert spin(executor, lambda: any('refused' in s.message for s in diagnostics), 3.0)
    finally:
        executor.shutdown()
        node.close()
        node.destroy_node()
        peer.destroy_node()

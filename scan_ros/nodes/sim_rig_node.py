"""sim_rig_node: the ROS side of the simulated rig (only inside bringup, next to the world).

It applies the tip force that ``sim/tip_wrench`` asks for (the bench's XYZ stage) to the
shared :class:`SimulatedRig` and reports the world's solver on /diagnostics. The world
itself is plain Python; the simulated devices reach it through the sim backends.
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node

from scan_ros import names
from scan_ros.nodes import diagnostics as diag


class SimRigNode(Node):
    """Applies sim/tip_wrench to ``rig`` (a SimulatedRig) and reports its health."""

    def __init__(self, rig: Any, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', names.DEFAULT_NAMESPACE)
        super().__init__('sim_rig_node', **kwargs)
        self.rig = rig
        self.wrenches = 0
        self.create_subscription(WrenchStamped, names.SIM_TIP_WRENCH, self._on_wrench, 10)
        self._diag = diag.DiagnosticsPublisher(self)
        self.create_timer(1.0, self._publish_diagnostics)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        if msg.header.frame_id not in ('', names.BASE_FRAME):
            self.get_logger().warning(
                f'sim/tip_wrench in frame {msg.header.frame_id!r} ignored: expected '
                f'{names.BASE_FRAME}')
            return
        force = (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z)
        try:
            self.rig.set_tip_force(force, msg.wrench.torque.y)
        except (ValueError, TypeError) as exc:
            self.get_logger().warning(f'sim/tip_wrench refused: {exc}')
            return
        self.wrenches += 1

    def _publish_diagnostics(self) -> None:
        values: dict[str, Any] = {'tip_force_n': [round(float(v), 4) for v in
                                                  self.rig.tip_force_n]}
        level, text = diag.OK, 'simulated rig running'
        status = getattr(self.rig, 'solver_status', None)
        if status is not None:
            values.update({k: v for k, v in vars(status).items()})
            last = getattr(status, 'last_error', '') or ''
            if last:
                level, text = diag.WARN, f'world solve problem: {last}'
        self._diag.publish([diag.status(self._diag.name('world'), level, text, 'sim',
                                        values)])

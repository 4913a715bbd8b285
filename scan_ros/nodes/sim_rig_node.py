"""sim_rig_node: the simulated rig's ROS face: the XYZ stage's tip force, and its health.

It applies ``sim/tip_wrench`` (geometry_msgs/WrenchStamped in ``scan_base``) to the rig,
publishes the true tip (``sim/tip``: position, and the bending angle as the rotation about
+y, at ``truth_rate_hz``; what experiments score a simulated run against) and reports the
world on /diagnostics (true tensions, bending, model failures). In-process it
uses the process's shared rig (the one the ``sim`` backends drive); with ``virtual_bench``
true it also exposes the rig's devices on pseudo-terminals, like the ``virtual_bench``
executable, so the experiments can load the tip of a virtual bench over ROS.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node

from scan_ros import names
from scan_ros.config import config_path, load_section, setting
from scan_ros.hardware.sim.config import load_sim_config
from scan_ros.hardware.sim.virtual_bench import SECTION, VirtualBench, VirtualBenchConfig
from scan_ros.hardware.sim.world import SimulatedRig, shared_rig
from scan_ros.nodes import diagnostics as diag
from scan_ros.nodes.parameters import declare_config
from scan_ros.nodes.runner import run_node


@dataclass
class SimRigNodeConfig:
    config_file: str = setting('', 'parameter file with the sim (and virtual_bench) sections; '
                               'empty = the shipped config/sim_rig.yaml', read_only=True)
    virtual_bench: bool = setting(False, 'also expose the rig on pseudo-terminals '
                                  '(the virtual_bench devices)', read_only=True)
    max_tip_force_n: float = setting(2.0, 'wrenches with a larger force, or not in scan_base, '
                                     'are refused [N]',
                                     low=0.0, high=100.0)
    truth_rate_hz: float = setting(25.0, 'sim/tip (the true tip) per second; 0 = none',
                                   low=0.0, high=1000.0, read_only=True)


class SimRigNode(Node):
    """Applies the stage's tip force to the simulated rig (see module docs)."""

    def __init__(self, rig: SimulatedRig | None = None, **kwargs) -> None:
        super().__init__('sim_rig_node',
                         namespace=kwargs.pop('namespace', names.DEFAULT_NAMESPACE), **kwargs)
        self.config = declare_config(self, SimRigNodeConfig)
        path = self.config.config_file or str(config_path('sim_rig.yaml'))
        if rig is None:
            rig = shared_rig(load_sim_config(path) if self.config.config_file else None)
        self.rig = rig
        self.bench: VirtualBench | None = None
        self.ports: dict[str, str] = {}
        if self.config.virtual_bench:
            self.bench = VirtualBench(rig, load_section(VirtualBenchConfig, path, SECTION))
            self.ports = self.bench.start()
            self.get_logger().info(f'virtual bench ports: {self.ports}')
        self.wrenches = 0
        self.refused = 0
        self.last_refusal = ''
        self.create_subscription(WrenchStamped, names.SIM_TIP_WRENCH, self._on_wrench, 10)
        self._truth_pub = self.create_publisher(PoseStamped, names.SIM_TIP, 10)
        if self.config.truth_rate_hz > 0:
            self.create_timer(1.0 / self.config.truth_rate_hz, self._publish_truth)
        self.diagnostics = diag.DiagnosticsPublisher(self)
        self.create_timer(1.0, self._publish_diagnostics)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f, m = msg.wrench.force, msg.wrench.torque
        values = (f.x, f.y, f.z, m.y)
        frame = msg.header.frame_id
        if frame not in ('', names.BASE_FRAME):
            self._refuse(f'tip wrench in frame {frame!r}, expected {names.BASE_FRAME}')
        elif not all(math.isfinite(v) for v in values):
            self._refuse('tip wrench has non-finite values')
        elif math.sqrt(f.x ** 2 + f.y ** 2 + f.z ** 2) > self.config.max_tip_force_n:
            self._refuse(f'tip force above max_tip_force_n ({self.config.max_tip_force_n} N)')
        else:
            self.rig.set_tip_force((f.x, f.y, f.z), m.y)
            self.wrenches += 1

    def _publish_truth(self) -> None:
        shape = self.rig.shape()
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = names.BASE_FRAME
        x, y, z = (float(v) for v in shape.tip_position_m)
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
        half = 0.5 * shape.bending_angle_rad
        msg.pose.orientation.y, msg.pose.orientation.w = math.sin(half), math.cos(half)
        self._truth_pub.publish(msg)

    def _refuse(self, reason: str) -> None:
        self.refused += 1
        self.last_refusal = reason
        self.get_logger().warning(reason, throttle_duration_sec=5.0)

    def _publish_diagnostics(self) -> None:
        status = self.rig.solver_status
        tensions = self.rig.tensions_n()
        shape = self.rig.shape()
        level, message = diag.OK, 'simulating'
        if status.held:
            level, message = diag.ERROR, f'model failed, shape held: {status.last_error}'
        elif status.last_error:
            level, message = diag.WARN, status.last_error
        elif self.last_refusal:
            level, message = diag.WARN, f'refused tip wrench: {self.last_refusal}'
        values = {f'{c}_tension_n': f'{t:.4f}' for c, t in tensions.items()}
        values.update(bending_angle_rad=f'{shape.bending_angle_rad:.4f}',
                      tip_force_n=list(self.rig.tip_force_n.round(4)),
                      model_solves=status.model_solves, model_failures=status.failures,
                      knots_stuck=status.stuck, wrenches=self.wrenches, refused=self.refused)
        values.update({f'port_{k}': v for k, v in self.ports.items()})
        self.diagnostics.publish([diag.status(self.diagnostics.name('world'), level, message,
                                              hardware_id='simulated_rig', values=values)])

    def close(self) -> None:
        """Stop the virtual-bench devices (safe to call twice)."""
        if self.bench is not None:
            self.bench.stop()
            self.bench = None


def main(args: list[str] | None = None) -> int:
    return run_node('sim_rig_node', SimRigNode, args)



if __name__ == '__main__':
    sys.exit(main())

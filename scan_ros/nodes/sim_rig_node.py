"""sim_rig_node: the simulated rig's ROS face: the XYZ stage's tip force, and its health.

It applies ``sim/tip_wrench`` (geometry_msgs/WrenchStamped in ``scan_base``) to the rig,
publishes the true tip (``sim/tip``: position, and the bending angle as the rotation about
+y, at ``truth_rate_hz``; what experiments score a simulated run against) and reports the
world on /diagnostics (true tensions, bending, model failures). In-process it
uses the process's shared rig (the one the ``sim`` backends drive); with ``virtual_bench``
true it is the virtual bench in its own process: it exposes the rig's devices on
pseudo-terminals, like the ``virtual_bench`` executable, publishes the simulated camera's
frames on camera/image_raw (sensor-data QoS, as a camera driver would) and writes that
camera's calibration for camera_node, so every node runs in its own process against it
(config/virtual_bench.yaml, launch/scan_sim.launch.py, ``bringup --processes``).

On shutdown the devices stay up until every emulated servo's torque is off (at most
``torque_off_grace_s``): a servo_node stopping at the same moment can still switch it off.
"""

from __future__ import annotations

import array
import math
import sys
import time
from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import Image

from scan_ros import names
from scan_ros.config import config_path, load_section, setting
from scan_ros.hardware.camera.source import Frame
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
    publish_camera: bool = setting(True, 'with virtual_bench: publish the simulated camera\'s '
                                   'frames on camera/image_raw', read_only=True)
    torque_off_grace_s: float = setting(
        3.0, 'with virtual_bench: on shutdown keep the devices up until every servo\'s torque '
        'is off, at most this long [s]', low=0.0, high=60.0, read_only=True)
    truth_rate_hz: float = setting(25.0, 'sim/tip (the true tip) per second; 0 = none',
                                   low=0.0, high=1000.0, read_only=True)


def image_message(frame: Frame, frame_id: str = names.CAMERA_FRAME) -> Image:
    """A sensor_msgs/Image (bgr8 or mono8) of a frame, stamped with its capture time."""
    image = frame.image
    msg = Image(height=image.shape[0], width=image.shape[1],
                encoding='bgr8' if image.ndim == 3 else 'mono8',
                step=image.shape[1] * (3 if image.ndim == 3 else 1))
    msg.data = array.array('B', image.tobytes())     # no per-byte check in the setter
    msg.header.stamp = Time(nanoseconds=int(round(frame.stamp_s * 1e9))).to_msg()
    msg.header.frame_id = frame_id
    return msg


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
        self.pub_image = None
        if self.config.virtual_bench:
            sink = None
            if self.config.publish_camera:
                self.pub_image = self.create_publisher(Image, names.CAMERA_IMAGE,
                                                       qos_profile_sensor_data)
                sink = self._publish_frame
            self.bench = VirtualBench(rig, load_section(VirtualBenchConfig, path, SECTION),
                                      camera_sink=sink)
            self.ports = self.bench.start()
            self.get_logger().info(f'virtual bench ports: {self.ports}')
            if self.bench.calibration_file:
                self.get_logger().info(f'simulated camera calibration: '
                                       f'{self.bench.calibration_file}')
        self.wrenches = 0
        self.refused = 0
        self.last_refusal = ''
        self.create_subscription(WrenchStamped, names.SIM_TIP_WRENCH, self._on_wrench, 10)
        self._truth_pub = self.create_publisher(PoseStamped, names.SIM_TIP, 10)
        if self.config.truth_rate_hz > 0:
            self.create_timer(1.0 / self.config.truth_rate_hz, self._publish_truth)
        self.diagnostics = diag.DiagnosticsPublisher(self)
        self.create_timer(1.0, self._publish_diagnostics)

    def _publish_frame(self, frame: Frame) -> None:
        self.pub_image.publish(image_message(frame))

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
        if self.bench is not None and self.bench.camera is not None:
            values['camera_frames'] = self.bench.camera.sent
        self.diagnostics.publish([diag.status(self.diagnostics.name('world'), level, message,
                                              hardware_id='simulated_rig', values=values)])

    def torque_on(self) -> list[int]:
        """Ids of the rig's servos whose torque is on."""
        return [i for i in self.rig.servo_ids if self.rig.torque_enabled(i)]

    def close(self) -> None:
        """Stop the virtual-bench devices once the servos' torque is off (safe to call twice)."""
        if self.bench is None:
            return
        deadline = time.monotonic() + self.config.torque_off_grace_s
        while self.torque_on() and time.monotonic() < deadline:
            time.sleep(0.02)
        still_on = self.torque_on()
        # printed: after Ctrl-C the ROS context (and /rosout) is already gone
        if still_on:
            print(f'sim_rig_node: servo torque still on at shutdown (ids {still_on}); the '
                  'virtual bench stops anyway', file=sys.stderr, flush=True)
        else:
            print('sim_rig_node: every servo\'s torque is off: stopping the virtual bench',
                  file=sys.stderr, flush=True)
        self.bench.stop()
        self.bench = None


def main(args: list[str] | None = None) -> int:
    return run_node('sim_rig_node', SimRigNode, args)



if __name__ == '__main__':
    sys.exit(main())

"""The package's main job on the simulated default (provisional): the model node fed with a
tension ramp, printing the predicted tip as it goes."""

from __future__ import annotations

import argparse
import math
import sys

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

from scan_ros import names
from scan_ros.nodes.model_node import ModelNode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='scan_demo', description=__doc__.splitlines()[0])
    parser.add_argument('--max-tension', type=float, default=7.0, help='ramp end [N]')
    parser.add_argument('--step', type=float, default=0.5, help='ramp step [N]')
    args = parser.parse_args(argv)
    if not (args.step > 0 and args.max_tension >= 0):
        print('scan_demo: error: --step must be > 0 and --max-tension >= 0', file=sys.stderr)
        return 2
    rclpy.init()
    model = ModelNode()
    probe = rclpy.create_node('scan_demo', namespace=names.DEFAULT_NAMESPACE)
    tips: list[PointStamped] = []
    probe.create_subscription(PointStamped, names.MODEL_TIP, tips.append, 10)
    pub = probe.create_publisher(JointState, names.TENSION, qos_profile_sensor_data)
    executor = SingleThreadedExecutor()
    executor.add_node(model)
    executor.add_node(probe)
    try:
        steps = int(math.floor(args.max_tension / args.step + 1e-9))
        print(f"{'T [N]':>6} {'tip x [mm]':>10} {'tip z [mm]':>10} {'angle [deg]':>11}")
        for i in range(steps + 1):
            tension = i * args.step
            msg = JointState(name=[names.CABLE_NAMES[0]], effort=[tension])
            msg.header.stamp = probe.get_clock().now().to_msg()
            count = len(tips)
            pub.publish(msg)
            for _ in range(500):
                executor.spin_once(timeout_sec=0.01)
                if len(tips) > count:
                    break
            if len(tips) == count:
                print(f'scan_demo: error: no prediction for {tension} N', file=sys.stderr)
                return 1
            tip = tips[-1].point
            angle = model._shape.bending_angle_rad if model._shape is not None else float('nan')
            print(f'{tension:6.2f} {tip.x * 1e3:10.3f} {tip.z * 1e3:10.3f} '
                  f'{math.degrees(angle):11.2f}')
    except KeyboardInterrupt:
        pass
    finally:
        executor.shutdown()
        model.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

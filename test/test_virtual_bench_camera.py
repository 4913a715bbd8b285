"""The virtual bench's camera: frames on camera/image_raw that camera_node tracks from the
calibration the bench wrote; on shutdown the devices outlive the servos' torque."""

from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from scan_ros import names
from scan_ros.hardware.camera.pushed import image_from_fields
from scan_ros.hardware.camera.source import Frame
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.world import SimulatedRig
from scan_ros.nodes.camera_node import CameraNode
from scan_ros.nodes.runner import stop_executor
from scan_ros.nodes.sim_rig_node import SimRigNode, image_message


def _bench_file(tmp_path, **extra) -> str:
    lines = ''.join(f'    {k}: {v}\n' for k, v in extra.items())
    path = tmp_path / 'bench.yaml'
    path.write_text('virtual_bench:\n  ros__parameters:\n'
                    f'    link_dir: {tmp_path / "dev"}\n    camera_fps: 15.0\n{lines}')
    return str(path)


def test_image_message_round_trips_through_the_camera_nodes_decoder():
    image = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    msg = image_message(Frame(image, 1700000000.25, 7))
    assert (msg.encoding, msg.width, msg.height, msg.step) == ('bgr8', 64, 48, 192)
    assert msg.header.frame_id == names.CAMERA_FRAME
    assert msg.header.stamp.sec == 1700000000
    assert abs(msg.header.stamp.nanosec - 250_000_000) < 1000     # float seconds in
    back = image_from_fields(msg.encoding, msg.height, msg.width, msg.step, bytes(msg.data))
    assert np.array_equal(back, image)


def test_camera_node_tracks_the_virtual_benchs_frames(ros_context, spin, tmp_path):
    rig = SimulatedRig(SimRigConfig(tip_force_n=[0.2, 0.0, 0.0]))
    config = _bench_file(tmp_path)
    bench = SimRigNode(rig=rig, context=ros_context, parameter_overrides=[
        Parameter('config_file', value=config), Parameter('virtual_bench', value=True)])
    calibration = tmp_path / 'dev' / 'camera_calibration.yaml'
    camera = CameraNode(context=ros_context, parameter_overrides=[
        Parameter('source', value='topic'), Parameter('calibration_file', value=str(calibration)),
        Parameter('marker_color', value='red')])
    probe = Node('probe', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
    images, tips = [], []
    probe.create_subscription(Image, names.CAMERA_IMAGE, images.append, qos_profile_sensor_data)
    probe.create_subscription(PointStamped, names.CAMERA_TIP, tips.append,
                              qos_profile_sensor_data)
    ex = MultiThreadedExecutor(num_threads=3, context=ros_context)
    for node in (bench, camera, probe):
        ex.add_node(node)
    try:
        assert calibration.is_file() and camera.tracker is not None
        assert camera.camera_transform is not None    # the bench's camera has intrinsics
        assert spin(ex, lambda: len(tips) >= 5, 20.0), (len(images), camera.problem)
        assert images[-1].encoding == 'bgr8' and (images[-1].width, images[-1].height) == \
            (640, 480)
        truth = rig.shape().tip_position_m
        assert truth[0] > 0.01                                  # the tip force bent it
        assert abs(tips[-1].point.x - truth[0]) < 0.3e-3, (tips[-1].point, truth)
        assert abs(tips[-1].point.z - truth[2]) < 0.3e-3
    finally:
        stop_executor(ex)
        bench.close()
        camera.destroy_node()
        bench.destroy_node()
        probe.destroy_node()
    assert not calibration.exists() and not (tmp_path / 'dev' / 'servo_bus').exists()


def test_devices_stay_up_until_torque_is_off(ros_context, tmp_path):
    rig = SimulatedRig(SimRigConfig())
    bench = SimRigNode(rig=rig, context=ros_context, parameter_overrides=[
        Parameter('config_file', value=_bench_file(tmp_path)),
        Parameter('virtual_bench', value=True), Parameter('publish_camera', value=False),
        Parameter('torque_off_grace_s', value=5.0)])
    rig.set_torque(rig.servo_ids[0], True)
    servo_bus = tmp_path / 'dev' / 'servo_bus'
    seen_during_wait = []

    def servo_node_turns_torque_off():
        time.sleep(0.5)
        seen_during_wait.append(servo_bus.exists())     # the bus is still there to write to
        rig.set_torque(rig.servo_ids[0], False)
    helper = threading.Thread(target=servo_node_turns_torque_off)
    helper.start()
    started = time.monotonic()
    bench.close()
    waited = time.monotonic() - started
    helper.join()
    bench.destroy_node()
    assert seen_during_wait == [True]
    assert 0.4 < waited < 4.0
    assert not servo_bus.exists()

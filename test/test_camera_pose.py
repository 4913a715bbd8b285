"""Where the camera is: the scan_base -> camera transform recovered from a calibration."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Image

from scan_ros import names
from scan_ros.hardware.camera.render import (
    ArcShape,
    ManipulatorRenderer,
    RenderStyle,
    render_checkerboard,
)
from scan_ros.hardware.camera.sim import SimCameraConfig, sim_camera_model
from scan_ros.nodes.camera_node import CameraNode, camera_transform
from scan_ros.tracking.calibration import (
    CameraModel,
    PlaneCalibration,
    calibrate_checkerboard,
    calibrate_two_point,
    camera_pose_in_base,
)


def _cam(tilt=(0.0, 0.0), dist=None, roll=0.0) -> CameraModel:
    return CameraModel.looking_at_plane(1280, 720, 0.12, 0.25, centre_m=(0.0, 0.019),
                                        tilt_rad=tilt, roll_rad=roll, dist_coeffs=dist)


def _truth(cam: CameraModel) -> np.ndarray:
    """The camera's pose in scan_base from the model's base -> camera (rvec, tvec)."""
    pose = np.eye(4)
    pose[:3, :3] = cam.rotation.T
    pose[:3, 3] = -cam.rotation.T @ np.asarray(cam.tvec, float)
    return pose


def _project_with(pose: np.ndarray, cam: CameraModel, points: np.ndarray) -> np.ndarray:
    """Pixels of scan_base points seen from ``pose`` with the camera's own lens."""
    rot = pose[:3, :3].T
    t = -rot @ pose[:3, 3]
    px, _ = cv2.projectPoints(points.reshape(-1, 1, 3), cv2.Rodrigues(rot)[0], t,
                              cam.camera_matrix, cam.dist_coeffs)
    return px.reshape(-1, 2)


@pytest.mark.parametrize('tilt,roll,dist', [
    ((0.0, 0.0), 0.0, None),
    ((0.3, -0.15), 0.2, [-0.1, 0.03, 0.001, -0.001, 0.0]),
    ((-0.4, 0.35), -0.5, None),
])
def test_exact_calibration_gives_the_camera_pose(tilt, roll, dist):
    cam = _cam(tilt, dist, roll)
    pose = camera_pose_in_base(PlaneCalibration.from_camera_model(cam))
    truth = _truth(cam)
    assert np.abs(pose[:3, :3] - truth[:3, :3]).max() < 1e-9
    assert np.abs(pose[:3, 3] - truth[:3, 3]).max() < 1e-9
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    # points off the bending plane (which the plane mapping alone cannot say) project alike
    points = np.array([[0.01, 0.02, 0.03], [-0.02, -0.015, 0.0], [0.0, 0.05, 0.04]])
    assert np.abs(_project_with(pose, cam, points) - cam.project(points)).max() < 1e-6


def test_level_camera_sits_on_the_minus_y_side_looking_along_plus_y():
    pose = camera_pose_in_base(PlaneCalibration.from_camera_model(_cam()))
    assert pose[:3, 3] == pytest.approx([0.0, -0.25, 0.019], abs=1e-12)
    assert pose[:3, 2] == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)   # optical axis
    assert pose[:3, 1] == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)  # image down = -z


def test_checkerboard_calibration_recovers_the_pose_within_a_millimetre():
    """From rendered boards (five views, lens distortion), not from the camera model."""
    kw = dict(tilt=(0.1, 0.05), dist=[-0.15, 0.05, 0.0, 0.0, 0.0])
    cam = _cam(**kw)
    images = []
    for i, (tx, ty) in enumerate([(0.0, 0.0), (0.35, 0.0), (-0.3, 0.25), (0.0, -0.35),
                                  (0.25, 0.3)]):
        view = _cam(tilt=(kw['tilt'][0] + tx, kw['tilt'][1] + ty), dist=kw['dist'])
        img, _ = render_checkerboard(view, 11, 7, 0.006, first_corner_xz=(-0.03, 0.044),
                                     seed=i)
        images.append(img)
    o, a = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.03]]))
    cal = calibrate_checkerboard(images, 11, 7, 0.006, o, a)
    pose, truth = camera_pose_in_base(cal), _truth(cam)
    position_error = np.linalg.norm(pose[:3, 3] - truth[:3, 3])
    angle_error = np.degrees(np.arccos(np.clip(
        (np.trace(pose[:3, :3].T @ truth[:3, :3]) - 1) / 2, -1.0, 1.0)))
    print(f'\ncamera pose from 5 board views: {position_error * 1e3:.3f} mm, '
          f'{angle_error:.3f} deg from the truth')
    assert position_error < 1e-3 and angle_error < 0.5


def test_no_intrinsics_no_pose():
    cal = calibrate_two_point(1280, 720, (640, 600), (640, 300), distance_m=0.03)
    assert camera_pose_in_base(cal) is None


def test_camera_transform_message():
    cam = _cam(tilt=(0.3, -0.15), roll=0.2)
    msg = camera_transform(PlaneCalibration.from_camera_model(cam))
    assert msg.header.frame_id == names.BASE_FRAME and msg.child_frame_id == names.CAMERA_FRAME
    q = msg.transform.rotation
    rot = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    t = msg.transform.translation
    truth = _truth(cam)
    assert np.abs(rot - truth[:3, :3]).max() < 1e-9
    assert np.abs(np.array([t.x, t.y, t.z]) - truth[:3, 3]).max() < 1e-9
    assert camera_transform(calibrate_two_point(1280, 720, (640, 600), (640, 300),
                                                distance_m=0.03)) is None


def test_camera_node_waits_for_a_calibration_file_then_tracks(ros_context, spin, tmp_path):
    """The virtual bench writes its camera's calibration when it starts: the node may be
    up first; it keeps trying and then tracks frames from camera/image_raw."""
    cam = sim_camera_model(640, 480, SimCameraConfig())
    path = tmp_path / 'later' / 'cal.yaml'
    node = CameraNode(context=ros_context, parameter_overrides=[
        Parameter('source', value='topic'), Parameter('calibration_file', value=str(path))])
    probe = Node('probe', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
    tips = []
    probe.create_subscription(PointStamped, names.CAMERA_TIP, tips.append,
                              qos_profile_sensor_data)
    image = probe.create_publisher(Image, names.CAMERA_IMAGE, qos_profile_sensor_data)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    shape = ArcShape(np.radians(60))
    frame = ManipulatorRenderer(cam, RenderStyle()).render(shape)
    msg = Image(height=480, width=640, encoding='bgr8', step=1920, data=frame.tobytes())
    try:
        assert node.calibration is None and 'no such file' in node.problem
        assert node.camera_transform is None
        spin(ex, lambda: False, 1.5)
        assert node.tracker is None
        path.parent.mkdir()
        PlaneCalibration.from_camera_model(cam).save(path)
        assert spin(ex, lambda: node.tracker is not None, 5.0)
        assert node.problem == '' and node.camera_transform is not None

        def send_until_tip():
            if not tips:
                image.publish(msg)
            return bool(tips)
        assert spin(ex, send_until_tip, 5.0)
        assert abs(tips[-1].point.x - shape.tip_position_m[0]) < 0.2e-3
    finally:
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()

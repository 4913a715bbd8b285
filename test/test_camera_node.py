"""camera_node in-process: simulated camera, image topic, lost track, diagnostics."""

from __future__ import annotations

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, Vector3Stamped
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image

from scan_ros import names
from scan_ros.hardware.camera.render import ArcShape, ManipulatorRenderer, RenderStyle
from scan_ros.hardware.camera.sim import SimCameraConfig, SimulatedCamera, sim_camera_model
from scan_ros.model import ScanModel, load_parameters
from scan_ros.nodes.camera_node import CameraNode
from scan_ros.tracking.calibration import PlaneCalibration

SMALL = [Parameter('width', value=640), Parameter('height', value=480)]


class Probe(Node):
    def __init__(self, context):
        super().__init__('camera_probe', namespace=names.DEFAULT_NAMESPACE, context=context)
        self.got = {k: [] for k in ('tip', 'path', 'error', 'debug', 'diag')}
        sensor = qos_profile_sensor_data
        for key, kind, topic, qos in (
                ('tip', PointStamped, names.CAMERA_TIP, sensor),
                ('path', Path, names.CAMERA_BACKBONE, sensor),
                ('error', Vector3Stamped, names.CAMERA_TIP_ERROR, 10),
                ('debug', CompressedImage, names.CAMERA_DEBUG_IMAGE, sensor),
                ('diag', DiagnosticArray, names.DIAGNOSTICS, 10)):
            self.create_subscription(kind, topic, self.got[key].append, qos)
        self.model_tip = self.create_publisher(PointStamped, names.MODEL_TIP, 10)
        self.image = self.create_publisher(Image, names.CAMERA_IMAGE, sensor)

    def status(self, task):
        for array in reversed(self.got['diag']):
            for st in array.status:
                if st.name == f'camera_node: {task}':
                    return st
        return None


def values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def make(ros_context, overrides=(), **kwargs):
    node = CameraNode(context=ros_context, parameter_overrides=list(overrides), **kwargs)
    probe = Probe(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    return node, probe, ex


def test_sim_camera_publishes_tip_backbone_error_and_diagnostics(ros_context, spin):
    shape = ScanModel(load_parameters()).solve(tension_a_n=4.0)
    node, probe, ex = make(ros_context, SMALL + [Parameter('marker_color', value='red')],
                           shape_source=lambda: shape)
    try:
        assert spin(ex, lambda: len(probe.got['tip']) >= 5 and probe.got['path'], 20.0)
        tip = probe.got['tip'][-1]
        assert tip.header.frame_id == names.BASE_FRAME
        measured = np.array([tip.point.x, tip.point.y, tip.point.z])
        assert np.linalg.norm(measured - shape.tip_position_m) < 0.2e-3
        path = probe.got['path'][-1]
        assert len(path.poses) == 39
        first = path.poses[0].pose.position
        assert abs(first.x) < 1e-6 and abs(first.z - 0.005) < 1e-6
        assert not probe.got['error'] and not probe.got['debug']     # no model, debug off

        predicted = PointStamped()
        predicted.header.frame_id = names.BASE_FRAME
        predicted.point.x, predicted.point.z = 0.02, 0.03
        probe.model_tip.publish(predicted)
        assert spin(ex, lambda: probe.got['error'], 15.0)
        err = probe.got['error'][-1].vector
        assert abs(err.x - (measured[0] - 0.02)) < 0.5e-3
        assert abs(err.z - (measured[2] - 0.03)) < 0.5e-3

        assert node.set_parameters([Parameter('publish_debug_image', value=True)])[0].successful
        assert spin(ex, lambda: probe.got['debug'], 15.0)
        jpeg = probe.got['debug'][-1]
        assert jpeg.format == 'jpeg'
        img = cv2.imdecode(np.frombuffer(bytes(jpeg.data), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (480, 640, 3)

        assert spin(ex, lambda: probe.status('tracking') is not None
                    and probe.status('camera') is not None, 15.0)
        cam, track = probe.status('camera'), probe.status('tracking')
        assert cam.level == DiagnosticStatus.OK and track.level == DiagnosticStatus.OK
        assert float(values(cam)['capture_rate_hz']) > 0
        assert 'dropped_frames' in values(cam)
        assert values(track)['state'] == 'tracking' and values(track)['marker'] == 'True'
        assert 0.0 < float(values(track)['confidence']) <= 1.0
        assert values(track)['confidence_limited_by']
    finally:
        node.destroy_node()


def test_lost_track_says_so_and_publishes_nothing(ros_context, spin):
    cfg = SimCameraConfig()
    camera = SimulatedCamera(lambda: ArcShape(np.radians(200)), sim_camera_model(640, 480, cfg),
                             RenderStyle(noise_std=3.0), fps=30.0)
    node, probe, ex = make(ros_context, SMALL, frame_source=camera)
    try:
        assert spin(ex, lambda: len(probe.got['tip']) >= 3, 20.0)
        camera.set_blank(True)
        assert spin(ex, lambda: node.result is not None and not node.result.ok, 15.0)
        spin(ex, lambda: False, 0.3)       # let frames in flight arrive
        count = len(probe.got['tip'])
        probe.got['diag'].clear()
        assert spin(ex, lambda: (s := probe.status('tracking')) is not None
                    and s.level == DiagnosticStatus.WARN, 15.0)
        status = probe.status('tracking')
        assert status.message.startswith('lost:') and 'base point' in status.message
        assert len(probe.got['tip']) == count
        camera.set_blank(False)
        assert spin(ex, lambda: len(probe.got['tip']) > count, 15.0)
    finally:
        node.destroy_node()


def test_image_topic_source_with_calibration_file(ros_context, spin, tmp_path):
    cam = sim_camera_model(640, 480, SimCameraConfig())
    path = tmp_path / 'cal.yaml'
    PlaneCalibration.from_camera_model(cam).save(path)
    node, probe, ex = make(ros_context, SMALL + [Parameter('source', value='topic'),
                                                 Parameter('calibration_file', value=str(path))])
    shape = ArcShape(np.radians(-120))
    frame = ManipulatorRenderer(cam, RenderStyle()).render(shape)
    try:
        assert spin(ex, lambda: probe.count_subscribers(names.CAMERA_IMAGE) > 0, 15.0)
        bad = Image(height=480, width=640, encoding='bgr8', step=1920, data=b'\x00' * 100)
        probe.image.publish(bad)
        msg = Image(height=480, width=640, encoding='rgb8', step=1920,
                    data=frame[:, :, ::-1].tobytes())
        msg.header.stamp.sec = 1234

        def send_until_tip():
            if not probe.got['tip']:
                probe.image.publish(msg)
            return bool(probe.got['tip'])
        assert spin(ex, send_until_tip, 20.0)
        tip = probe.got['tip'][-1]
        assert tip.header.stamp.sec == 1234
        assert abs(tip.point.x - shape.tip_position_m[0]) < 0.2e-3
        assert spin(ex, lambda: (s := probe.status('camera')) is not None
                    and int(values(s).get('rejected_messages', 0)) >= 1, 15.0)
    finally:
        node.destroy_node()


def test_missing_calibration_missing_camera_and_bad_parameters(ros_context, spin, tmp_path):
    node, probe, ex = make(ros_context, SMALL + [Parameter('source', value='v4l2'),
                                                 Parameter('device', value='/dev/video_missing')])
    try:
        assert spin(ex, lambda: probe.status('camera') is not None
                    and probe.status('tracking') is not None, 15.0)
        cam, track = probe.status('camera'), probe.status('tracking')
        assert cam.level == DiagnosticStatus.ERROR and '/dev/video_missing' in cam.message
        assert track.level == DiagnosticStatus.ERROR and 'calibration_file' in track.message
        assert not node.set_parameters([Parameter('step_m', value=1.0)])[0].successful
        assert not node.set_parameters([Parameter('source', value='sim')])[0].successful
        result = node.set_parameters([Parameter('marker_color', value='purple')])[0]
        assert not result.successful and 'marker_color' in result.reason
    finally:
        node.destroy_node()


def test_tracker_parameters_apply_at_runtime(ros_context, spin):
    node, probe, ex = make(ros_context, SMALL, shape_source=lambda: ArcShape(0.5))
    try:
        assert spin(ex, lambda: probe.got['tip'], 20.0)
        assert node.tracker.marker is None
        assert node.set_parameters([Parameter('marker_color', value='green')])[0].successful
        assert node.tracker.marker is not None and node.config.marker_color == 'green'
        # the simulated bead was not drawn (the sim's marker is fixed at start): lost
        assert spin(ex, lambda: node.result is not None and not node.result.ok
                    and 'marker' in node.result.reason, 15.0)
    finally:
        node.destroy_node()


def test_rig_parameter_files_load():
    from scan_ros.config import config_path, load_section
    from scan_ros.nodes.camera_node import CameraNodeConfig
    sim = load_section(CameraNodeConfig, config_path('sim_rig.yaml'), 'camera_node')
    real = load_section(CameraNodeConfig, config_path('real_rig.yaml'), 'camera_node')
    assert sim.source == 'sim' and sim.marker_color == 'red'
    assert real.source == 'v4l2' and real.pixel_format == 'MJPG'


def _replay(ros_context, spin, folder, cal, count):
    """Replay ``folder`` through camera_node once; the published tips and the node."""
    node, probe, ex = make(ros_context, SMALL + [
        Parameter('source', value='file'), Parameter('file_path', value=str(folder)),
        Parameter('file_rate_hz', value=1000.0), Parameter('calibration_file', value=str(cal)),
        Parameter('marker_color', value='red')])
    try:
        assert spin(ex, lambda: node.grabber.finished and node.grabber.take() is None
                    and node.processed >= count, 20.0), (node.processed, count)
        spin(ex, lambda: False, 1.0)          # the last tips in flight
        return [(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                 np.array([m.point.x, m.point.z])) for m in probe.got['tip']], node.processed
    finally:
        node.destroy_node()


def test_replay_tracks_every_frame_in_order_on_its_own_clock(ros_context, spin, tmp_path):
    """The same recording gives the same answer however busy the machine is.

    Replayed at 1000 frames/s, far faster than tracking: a live camera's newest-frame-wins
    capture would skip frames (which ones depends on the machine's load) and stamp them
    when read, so the jump check would pass or hold back the jump between the two shapes
    at random. A replay is lossless and stamped on the recording's clock.
    """
    cam = sim_camera_model(640, 480, SimCameraConfig())
    cal = tmp_path / 'cal.yaml'
    PlaneCalibration.from_camera_model(cam).save(cal)
    renderer = ManipulatorRenderer(cam, RenderStyle(marker='red', noise_std=3.0))
    a, b = ArcShape(0.3), ArcShape(1.4)
    folder = tmp_path / 'run'
    folder.mkdir()
    for i in range(8):
        cv2.imwrite(str(folder / f'{i:03d}.png'), renderer.render(a if i < 4 else b, i))
    jump = np.linalg.norm(a.tip_position_m - b.tip_position_m)
    assert jump > 0.002 + 0.3 * 0.001 * 5          # more than the gate allows in 5 frames
    tips, processed = _replay(ros_context, spin, folder, cal, 8)
    assert processed == 8                           # not one frame skipped
    # frame 0 starts a track (confirmed by frame 1), frame 4 jumps (held back, confirmed
    # by frame 5): 3 tips of a, then 3 of b, in order
    truth = [a.tip_position_m[[0, 2]]] * 3 + [b.tip_position_m[[0, 2]]] * 3
    assert len(tips) == 6
    for (_, tip), true in zip(tips, truth, strict=True):
        assert np.linalg.norm(tip - true) < 0.1e-3
    stamps = np.array([s for s, _ in tips])
    assert np.allclose(np.diff(stamps), [1e-3, 1e-3, 2e-3, 1e-3, 1e-3], atol=2e-6)


def test_a_second_tip_publisher_is_reported(ros_context, spin):
    """Tips of two camera nodes on one topic would interleave into a wrong track."""
    node, probe, ex = make(ros_context, SMALL, shape_source=lambda: ArcShape(0.5))
    other = Node('other_camera', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
    other.create_publisher(PointStamped, names.CAMERA_TIP, qos_profile_sensor_data)
    try:
        assert spin(ex, lambda: (s := probe.status('tracking')) is not None
                    and s.level == DiagnosticStatus.WARN and 'other node' in s.message, 20.0)
        assert values(probe.status('tracking'))['other_tip_publishers'] == '1'
    finally:
        other.destroy_node()
        node.destroy_node()

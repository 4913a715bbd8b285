"""Which frame source the camera node reads, and how to build it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from scan_ros import names
from scan_ros.config import setting
from scan_ros.hardware.camera.pushed import PushSource
from scan_ros.hardware.camera.render import RenderStyle
from scan_ros.hardware.camera.replay import FileSource
from scan_ros.hardware.camera.sim import SimCameraConfig, SimulatedCamera, straight_shape_source
from scan_ros.hardware.camera.source import CameraError, FrameSource
from scan_ros.hardware.camera.v4l2 import PIXEL_FORMATS, V4L2Source
from scan_ros.tracking.calibration import CameraModel
from scan_ros.tracking.tracker import TrackerConfig

SOURCES = ('v4l2', 'file', 'topic', 'sim')


@dataclass
class CameraSourceConfig:
    """Frame source settings (camera_node parameters)."""

    source: str = setting('sim', 'where frames come from', choices=SOURCES, read_only=True)
    device: str = setting('/dev/video0', 'V4L2 device path or index (source v4l2)',
                          read_only=True)
    width: int = setting(1280, 'image width asked of the camera (and of the sim) [px]',
                         low=16, high=8192, read_only=True)
    height: int = setting(720, 'image height asked of the camera (and of the sim) [px]',
                          low=16, high=8192, read_only=True)
    fps: float = setting(30.0, 'frame rate asked of the camera (and of the sim) [1/s]',
                         low=0.5, high=480.0, read_only=True)
    pixel_format: str = setting('MJPG', 'V4L2 pixel format (UVC cameras give high '
                                'resolutions only as MJPG)', choices=PIXEL_FORMATS,
                                read_only=True)
    file_path: str = setting('', 'video file or image folder to replay (source file)',
                             read_only=True)
    file_loop: bool = setting(False, 'replay the file again from the start at its end '
                              '(otherwise the camera status turns WARN "replay finished")',
                              read_only=True)
    file_rate_hz: float = setting(0.0, 'replay rate; 0 = as recorded (folders: 30)',
                                  low=0.0, high=1000.0, read_only=True)
    reconnect_interval_s: float = setting(1.0, 'wait before reopening a failed camera [s]',
                                          low=0.05, high=60.0, read_only=True)


@dataclass
class CameraNodeConfig(CameraSourceConfig, TrackerConfig, SimCameraConfig):
    """Every camera_node parameter: source, tracking, simulated camera and these.

    Here rather than in the node so that the offline tools (camera_track) read the same
    parameter files without rclpy.
    """

    calibration_file: str = setting('', 'calibration YAML written by camera_calibrate; empty '
                                    'with source sim = the simulated camera\'s exact model',
                                    read_only=True)
    frame_id: str = setting(names.BASE_FRAME, 'frame of the published tip, backbone and '
                            'tip error', read_only=True)
    publish_debug_image: bool = setting(False, 'publish the annotated JPEG debug image (walk '
                                        'green, bridged yellow, tip a white cross, state and '
                                        'confidence)')
    debug_image_rate_hz: float = setting(5.0, 'most debug images per second', low=0.1,
                                         high=120.0)
    debug_jpeg_quality: int = setting(80, 'JPEG quality of the debug image', low=10, high=100)
    prediction_timeout_s: float = setting(0.5, 'a model/tip older than this is not compared',
                                          low=0.0, high=60.0)
    no_frame_timeout_s: float = setting(2.0, 'diagnostics ERROR after this long without a '
                                        'frame [s]', low=0.1, high=600.0)
    publish_camera_transform: bool = setting(
        True, 'publish scan_base -> scan_camera_optical on /tf_static from the calibration '
        '(needs its intrinsics, and tf2_msgs)', read_only=True)


def make_source(cfg: CameraSourceConfig, *, sim_camera: CameraModel | None = None,
                sim_style: RenderStyle | None = None,
                shape_source: Callable[[], Any] | None = None, sim_seed: int = 0
                ) -> FrameSource:
    """The frame source ``cfg`` asks for (the sim needs its camera model and style)."""
    if cfg.source == 'v4l2':
        return V4L2Source(cfg.device, cfg.width, cfg.height, cfg.fps, cfg.pixel_format)
    if cfg.source == 'file':
        if not cfg.file_path:
            raise CameraError('source file needs the parameter file_path')
        return FileSource(cfg.file_path, cfg.file_rate_hz, cfg.file_loop)
    if cfg.source == 'topic':
        return PushSource()
    if cfg.source == 'sim':
        if sim_camera is None:
            raise CameraError('simulated camera needs a camera model')
        return SimulatedCamera(shape_source or straight_shape_source(), sim_camera, sim_style,
                               cfg.fps, sim_seed)
    raise CameraError(f'unknown frame source {cfg.source!r} ({", ".join(SOURCES)})')

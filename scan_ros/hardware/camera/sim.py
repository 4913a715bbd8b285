"""The simulated rig's camera: renders the manipulator's current shape as camera frames.

The shape comes from a callable ``shape_source() -> Shape`` (the simulated world's
manipulator, or anything with ``frames`` (n + 1, 4, 4) in scan_base metres); the camera
model gives the image geometry, so ground truth is known exactly and the tracker's
calibration is :meth:`PlaneCalibration.from_camera_model` of the same model.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from scan_ros.config import setting
from scan_ros.hardware.camera.render import (
    MARKER_BGR,
    ArcShape,
    ManipulatorRenderer,
    Occluder,
    RenderStyle,
    frames_of,
)
from scan_ros.hardware.camera.source import CameraError, Frame, FrameSource
from scan_ros.tracking.calibration import CameraModel


@dataclass
class SimCameraConfig:
    """How the simulated camera sees the bench (camera_node parameters ``sim_*``, read-only;
    the same fields describe the virtual bench's camera)."""

    sim_field_of_view_m: float = setting(
        0.12, 'width of the bending plane seen by the simulated camera [m]',
        low=0.01, high=2.0, read_only=True)
    sim_distance_m: float = setting(0.25, 'simulated camera to bending plane [m]',
                                    low=0.02, high=5.0, read_only=True)
    sim_centre_x_m: float = setting(0.0, 'plane point x at the image centre [m]',
                                    low=-1.0, high=1.0, read_only=True)
    sim_centre_z_m: float = setting(0.019, 'plane point z at the image centre [m]',
                                    low=-1.0, high=1.0, read_only=True)
    sim_tilt_deg: float = setting(
        0.0, 'tilt of the simulated camera about the image x axis (an oblique view) [deg]',
        low=-60.0, high=60.0, read_only=True)
    sim_noise_std: float = setting(3.0, 'sensor noise of the simulated camera [grey levels]',
                                   low=0.0, high=50.0, read_only=True)
    sim_blur_sigma_px: float = setting(0.8, 'optical blur of the simulated camera [px]',
                                       low=0.0, high=10.0, read_only=True)
    sim_lighting_variation: float = setting(
        0.05, 'relative brightness swing of the simulated lighting', low=0.0, high=0.5,
        read_only=True)
    sim_seed: int = setting(0, 'random seed of the simulated image noise', low=0,
                            high=1000000, read_only=True)


def sim_camera_model(width: int, height: int, cfg: SimCameraConfig) -> CameraModel:
    return CameraModel.looking_at_plane(
        width, height, cfg.sim_field_of_view_m, cfg.sim_distance_m,
        centre_m=(cfg.sim_centre_x_m, cfg.sim_centre_z_m),
        tilt_rad=(math.radians(cfg.sim_tilt_deg), 0.0))


def sim_style(cfg: SimCameraConfig, marker: str = 'none', diameter_m: float = 0.0032,
              marker_diameter_m: float = 0.0035, marker_offset_m: float = 0.0) -> RenderStyle:
    if marker != 'none' and marker not in MARKER_BGR:
        raise CameraError(f'simulated camera: no marker colour {marker!r}')
    return RenderStyle(diameter_m=diameter_m, marker=marker, marker_diameter_m=marker_diameter_m,
                       marker_offset_m=marker_offset_m, noise_std=cfg.sim_noise_std,
                       blur_sigma_px=cfg.sim_blur_sigma_px,
                       lighting_variation=cfg.sim_lighting_variation)


def straight_shape_source() -> Callable[[], Any]:
    """A shape source for a sim camera with no simulated world: the relaxed manipulator."""
    try:
        from scan_ros.model import ScanModel, load_parameters
        shape = ScanModel(load_parameters()).solve(tension_a_n=0.0, tension_b_n=0.0)
    except Exception:  # the model's file is broken: fall back to the nominal geometry
        shape = ArcShape(0.0)
    return lambda: shape


class SimulatedCamera(FrameSource):
    """Renders ``shape_source()`` at ``fps`` frames per second (0 = as fast as read).

    ``occluders`` may be changed at any time (tests hide parts of the manipulator with
    them). Each frame's ``meta`` carries the true tip position ``tip_m``.
    """

    def __init__(self, shape_source: Callable[[], Any], camera: CameraModel,
                 style: RenderStyle | None = None, fps: float = 30.0, seed: int = 0,
                 occluders: Sequence[Occluder] = ()) -> None:
        if not callable(shape_source):
            raise CameraError('simulated camera: shape_source must be callable')
        self.name = 'simulated camera'
        self.shape_source = shape_source
        self.camera = camera
        self.renderer = ManipulatorRenderer(camera, style, seed)
        self.fps = float(fps)
        self.occluders = list(occluders)
        self.blank = False            # True: render no manipulator at all (an empty scene)
        self._lock = threading.Lock()
        self._seq = 0
        self._next_due = 0.0
        self._open = False

    def open(self) -> None:
        self._open = True
        self._next_due = time.monotonic()

    def close(self) -> None:
        self._open = False

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        if not self._open:
            raise CameraError('simulated camera: not open')
        if self.fps > 0:
            wait = self._next_due - time.monotonic()
            if wait > timeout_s:
                time.sleep(timeout_s)
                return None
            if wait > 0:
                time.sleep(wait)
            period = 1.0 / self.fps
            self._next_due = max(self._next_due + period, time.monotonic() - period)
        captured = time.time()     # the moment the shape is taken (rendering comes after)
        try:
            shape = self.shape_source()
            frames = frames_of(shape)
        except Exception as exc:
            raise CameraError(f'simulated camera: shape source failed: {exc}') from None
        self._seq += 1
        with self._lock:
            occluders = list(self.occluders)
            blank = self.blank
        if blank:
            image = self.renderer.render_empty(self._seq)
        else:
            image = self.renderer.render(frames, self._seq, occluders)
        return Frame(image, captured, self._seq, {'tip_m': frames[-1][:3, 3].copy()})

    def set_occluders(self, occluders: Sequence[Occluder]) -> None:
        with self._lock:
            self.occluders = list(occluders)

    def set_blank(self, blank: bool) -> None:
        with self._lock:
            self.blank = bool(blank)

    def info(self) -> dict[str, str]:
        return {'source': 'simulated', 'size': f'{self.camera.width}x{self.camera.height}',
                'fps': f'{self.fps:g}'}


def arc_source(angle_rad: float) -> Callable[[], ArcShape]:
    """A shape source of one fixed constant-curvature shape."""
    shape = ArcShape(angle_rad)
    return lambda: shape


"""Shared scenes of the camera tests: model shapes over the model's range, sim cameras."""

from __future__ import annotations

import functools

import numpy as np

from scan_ros.hardware.camera.render import ManipulatorRenderer, RenderStyle, centreline
from scan_ros.model import ScanModel, load_parameters
from scan_ros.tracking.calibration import CameraModel, PlaneCalibration
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig


@functools.lru_cache(maxsize=1)
def model_shapes() -> tuple[tuple[str, object], ...]:
    """(label, Shape) over the model's range: both cables 0-9 N, tip forces both ways."""
    model = ScanModel(load_parameters())
    cases = [(f'a={t:g}N', dict(tension_a_n=t)) for t in (0.0, 1.0, 2.5, 4.0, 5.5, 7.0, 9.0)]
    cases += [(f'b={t:g}N', dict(tension_b_n=t)) for t in (1.0, 2.5, 4.0, 5.5, 7.0, 9.0)]
    cases += [(f'Fx={f:+g}N', dict(tip_force_n=(f, 0.0, 0.0))) for f in (-0.4, -0.2, 0.2, 0.4)]
    cases += [('a=3N,Fx=-0.3N', dict(tension_a_n=3.0, tip_force_n=(-0.3, 0.0, 0.0))),
              ('b=2N,Fx=+0.3N', dict(tension_b_n=2.0, tip_force_n=(0.3, 0.0, 0.0))),
              ('a=7N,Fz=-0.3N', dict(tension_a_n=7.0, tip_force_n=(0.0, 0.0, -0.3)))]
    return tuple((label, model.solve(**kw)) for label, kw in cases)


def bench_camera(width: int = 1280, height: int = 720, **kw) -> CameraModel:
    """The bench's view: 0.12 m of the bending plane across the image, 0.25 m away."""
    kw.setdefault('centre_m', (0.0, 0.019))
    return CameraModel.looking_at_plane(width, height, kw.pop('fov', 0.12), 0.25, **kw)


def setup(marker: str = 'none', width: int = 1280, height: int = 720, seed: int = 0,
          style: dict | None = None, tracker: dict | None = None, camera: CameraModel | None = None
          ) -> tuple[ManipulatorRenderer, BackboneTracker]:
    cam = camera or bench_camera(width, height)
    st = dict(marker=marker, noise_std=3.0, blur_sigma_px=0.8, lighting_variation=0.08)
    st.update(style or {})
    renderer = ManipulatorRenderer(cam, RenderStyle(**st), seed=seed)
    cfg = dict(marker_color=marker, confirm_frames=1)
    cfg.update(tracker or {})
    return renderer, BackboneTracker(PlaneCalibration.from_camera_model(cam),
                                     TrackerConfig(**cfg))


def centreline_distance(points_m: np.ndarray, shape) -> float:
    """Largest distance [m] of tracked backbone points from the true (rendered) centreline."""
    line, _ = centreline(shape.frames, per_segment=20)
    d = np.linalg.norm(points_m[:, None, :] - line[None, :, :], axis=2)
    return float(d.min(axis=1).max())

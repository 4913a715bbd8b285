"""Camera tracking speed on one core, and its tip error on the same rendered frames.

    python bench/bench_camera.py

Frames are rendered by the simulated camera (0.12 m of the bending plane across the image,
sensor noise, blur) from model shapes over the range (both cables 0-9 N). Timed is
``BackboneTracker.track`` alone (grey conversion, the walk, the marker, the mapping to
metres and the checks), with OpenCV limited to one thread. ``tracking_fps_*`` is the slower
of the two modes (tube end, red marker); both are reported too. Each figure is the median
of five passes over the frames.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scan_ros.hardware.camera.render import ManipulatorRenderer, RenderStyle  # noqa: E402
from scan_ros.model import ScanModel, load_parameters  # noqa: E402
from scan_ros.tracking.calibration import CameraModel, PlaneCalibration  # noqa: E402
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig  # noqa: E402

SIZES = ((640, 480), (1920, 1080))


def shapes() -> list:
    model = ScanModel(load_parameters())
    out = [model.solve(tension_a_n=t) for t in (0.0, 2.0, 4.0, 6.0, 8.0)]
    out += [model.solve(tension_b_n=t) for t in (2.0, 5.0, 9.0)]
    return out


def measure(width: int, height: int, marker: str, cases: list, passes: int = 5
            ) -> tuple[float, float]:
    """(frames per second, worst tip error [mm]) of one image size and mode."""
    cam = CameraModel.looking_at_plane(width, height, 0.12, 0.25, centre_m=(0.0, 0.019))
    renderer = ManipulatorRenderer(cam, RenderStyle(marker=marker, lighting_variation=0.05))
    frames = [renderer.render(s, i) for i, s in enumerate(cases)]
    tracker = BackboneTracker(PlaneCalibration.from_camera_model(cam),
                              TrackerConfig(marker_color=marker, confirm_frames=1))
    worst = 0.0
    for shape, frame in zip(cases, frames, strict=True):
        res = tracker.measure(frame)
        if not res.ok:
            raise RuntimeError(f'tracking failed in the benchmark: {res.reason}')
        worst = max(worst, float(np.linalg.norm(res.tip_m - shape.tip_position_m)))
    rates = []
    stamp = 0.0
    for _ in range(passes):
        repeat = max(1, int(40 / len(frames)))
        start = time.perf_counter()
        for _ in range(repeat):
            for frame in frames:
                tracker.reset()             # every frame is a jump here: no gate effects
                tracker.track(frame, stamp)
                stamp += 1.0
        rates.append(repeat * len(frames) / (time.perf_counter() - start))
    return float(np.median(rates)), 1000.0 * worst


def run() -> dict[str, float]:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        cases = shapes()
        out: dict[str, float] = {}
        for w, h in SIZES:
            fps_end, err_end = measure(w, h, 'none', cases)
            fps_marker, err_marker = measure(w, h, 'red', cases)
            out[f'tracking_fps_{w}x{h}'] = min(fps_end, fps_marker)
            out[f'tracking_fps_{w}x{h}_tube_end'] = fps_end
            out[f'tracking_fps_{w}x{h}_marker'] = fps_marker
            out[f'tracking_tip_error_mm_max_{w}x{h}_tube_end'] = err_end
            out[f'tracking_tip_error_mm_max_{w}x{h}_marker'] = err_marker
        return out
    finally:
        cv2.setNumThreads(threads)


if __name__ == '__main__':
    for key, value in run().items():
        print(f'{key:48s} {value:10.3f}')

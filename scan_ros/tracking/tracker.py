"""Tip and backbone of the manipulator from one camera frame, in scan_base metres.

:class:`BackboneTracker` combines the walk along the tube (:mod:`.tracer`), the optional
coloured tip marker (:mod:`.marker`) and the calibration (:mod:`.calibration`), and checks
every result for plausibility before it is reported:

* the traced path from the base to the tip must be as long as the manipulator
  (``manipulator_length_m`` within ``length_tolerance``), since the backbone does not
  stretch: a hidden tip or a walk onto something else shows up as a wrong length;
* with a marker, the marker must sit at the end of the traced backbone (or, when part of
  the backbone is hidden, be reachable from the end of its visible part);
* the tip may move at most ``max_tip_jump_m + max_tip_speed_m_s * dt`` between frames,
  and a new track (at start, after a loss or after a rejected jump) is reported only once
  ``confirm_frames`` consecutive frames agree.

When any check fails the result says ``lost`` and why; it never carries a stale tip.
Nothing here imports rclpy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from scan_ros.config import setting
from scan_ros.tracking.calibration import PlaneCalibration
from scan_ros.tracking.marker import MARKER_COLORS, MarkerFinder
from scan_ros.tracking.tracer import Trace, TraceParams, Tracer

TRACKING, ACQUIRING, LOST = 'tracking', 'acquiring', 'lost'


@dataclass
class TrackerConfig:
    """Tracking settings (metres, seconds); a camera_node parameter each."""

    manipulator_length_m: float = setting(
        0.038, 'flexible length of the manipulator, base point to tip [m]', low=0.005, high=0.5)
    manipulator_diameter_m: float = setting(
        0.0032, 'outer diameter of the manipulator [m]', low=0.0003, high=0.02)
    base_x_m: float = setting(0.0, 'x of the base point (where the flexible part starts) [m]',
                              low=-0.5, high=0.5)
    base_z_m: float = setting(0.005, 'z of the base point: the top of the 5 mm robot base [m]',
                              low=-0.5, high=0.5)
    length_tolerance: float = setting(
        0.03, 'accepted relative error of the traced length', low=0.005, high=0.5)
    step_m: float = setting(0.0008, 'step of the walk along the backbone [m]',
                            low=0.0001, high=0.01)
    max_gap_m: float = setting(0.008, 'longest hidden stretch of backbone bridged [m]',
                               low=0.0, high=0.05)
    foreground: str = setting('dark', 'the manipulator is darker or brighter than the '
                              'background', choices=('dark', 'bright'))
    min_contrast: float = setting(20.0, 'least grey-level contrast of manipulator against '
                                  'background', low=1.0, high=255.0)
    marker_color: str = setting('none', 'colour of the tip marker; none = track the tube end',
                                choices=MARKER_COLORS)
    marker_diameter_m: float = setting(0.0035, 'diameter of the tip marker (one seen at under '
                                       '60 % of its area is not trusted) [m]',
                                       low=0.0005, high=0.02)
    marker_offset_m: float = setting(0.0, 'marker centre beyond the tip along the tip axis [m]',
                                     low=-0.02, high=0.02)
    marker_hue_tolerance_deg: float = setting(20.0, 'accepted hue deviation of the marker '
                                              '[deg]', low=1.0, high=90.0)
    marker_min_saturation: int = setting(90, 'least saturation of marker pixels (0-255)',
                                         low=0, high=255)
    marker_min_value: int = setting(60, 'least brightness of marker pixels (0-255)',
                                    low=0, high=255)
    max_tip_jump_m: float = setting(0.002, 'tip move accepted between frames at any speed [m]',
                                    low=0.0, high=0.1)
    max_tip_speed_m_s: float = setting(0.3, 'fastest plausible tip speed [m/s]',
                                       low=0.0, high=10.0)
    confirm_frames: int = setting(2, 'agreeing frames needed to (re)start a track or to '
                                  'accept a jump',
                                  low=1, high=30)
    backbone_points: int = setting(39, 'points of the published backbone polyline',
                                   low=2, high=500)
    base_exclusion_width_m: float = setting(
        0.010, 'width of the base block region below the base point the walk avoids [m]',
        low=0.0, high=0.2)
    base_exclusion_depth_m: float = setting(
        0.015, 'depth of that region below the base point [m]', low=0.0, high=0.2)


@dataclass
class TrackResult:
    """One frame's measurement. ``tip_m``/``backbone_m`` are None unless ``ok``."""

    ok: bool
    state: str
    reason: str = ''
    stamp_s: float = 0.0
    tip_m: np.ndarray | None = None          # (3,) in scan_base
    backbone_m: np.ndarray | None = None     # (k, 3) base to tip, None if partly unseen
    length_m: float | None = None            # traced base-to-tip length
    bridged_m: float = 0.0                   # length of backbone coasted over (hidden)
    used_marker: bool = False
    tip_px: np.ndarray | None = None
    trace: Trace | None = None
    duration_s: float = 0.0
    extra: dict = field(default_factory=dict)


def _polyline_length(p: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def resample(path: np.ndarray, count: int) -> np.ndarray:
    """``count`` points evenly spaced along a polyline (first and last kept)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    path, s = path[keep], np.concatenate([[0.0], np.cumsum(seg[seg > 1e-12])])
    if len(path) < 2:
        return np.repeat(path[:1], count, axis=0)
    u = np.linspace(0.0, s[-1], count)
    return np.column_stack([np.interp(u, s, path[:, i]) for i in range(path.shape[1])])


class TipGate:
    """Temporal plausibility: jump limit and confirmation of new tracks."""

    def __init__(self, jump_m: float, speed_m_s: float, confirm_frames: int) -> None:
        self.jump_m, self.speed_m_s, self.confirm = jump_m, speed_m_s, confirm_frames
        self.reset()

    def reset(self) -> None:
        self.last: tuple[np.ndarray, float] | None = None
        self.candidates: list[tuple[np.ndarray, float]] = []

    def _near(self, a: tuple[np.ndarray, float], tip: np.ndarray, stamp: float) -> float:
        limit = self.jump_m + self.speed_m_s * max(0.0, stamp - a[1])
        return float(np.linalg.norm(tip - a[0])) - limit

    def update(self, tip: np.ndarray | None, stamp: float) -> tuple[str, str]:
        """State after this frame's tip (None = not measured) and the reason if not tracking.

        A tip far from the track is held back; the track goes on if the next tips are near
        it again (a single wild frame), and moves to the new place once ``confirm_frames``
        consecutive tips agree there (a real fast move).
        """
        if tip is None:
            self.reset()
            return LOST, ''
        if self.last is not None and self._near(self.last, tip, stamp) <= 0:
            self.last, self.candidates = (tip, stamp), []
            return TRACKING, ''
        if self.candidates and self._near(self.candidates[-1], tip, stamp) <= 0:
            self.candidates.append((tip, stamp))
        else:
            self.candidates = [(tip, stamp)]
        if len(self.candidates) >= self.confirm:
            self.last, self.candidates = (tip, stamp), []
            return TRACKING, ''
        if self.last is not None:
            jump = float(np.linalg.norm(tip - self.last[0]))
            return ACQUIRING, f'tip jumped {1000 * jump:.1f} mm; confirming'
        return ACQUIRING, f'confirming a new track ({len(self.candidates)}/{self.confirm})'


class BackboneTracker:
    """Measures tip and backbone in frames of one calibrated camera."""

    def __init__(self, calibration: PlaneCalibration, config: TrackerConfig | None = None
                 ) -> None:
        self.cal = calibration
        self.cfg = cfg = config or TrackerConfig()
        base = np.array([cfg.base_x_m, cfg.base_z_m])
        self.base_xz = base
        ppm = calibration.px_per_m(base)
        self.px_per_m = ppm
        ref = calibration.plane_to_pixels(np.array([base, base + (0.0, 0.002)]))
        self.base_px = ref[0]
        self.direction_px = (ref[1] - ref[0]) / np.linalg.norm(ref[1] - ref[0])
        hw, depth = cfg.base_exclusion_width_m / 2, cfg.base_exclusion_depth_m
        top = base[1] - 0.25 * cfg.step_m
        excl = None
        if hw > 0 and depth > 0:
            rect = np.array([[base[0] - hw, top], [base[0] + hw, top],
                             [base[0] + hw, top - depth], [base[0] - hw, top - depth]])
            excl = calibration.plane_to_pixels(rect).astype(np.float32).reshape(-1, 1, 2)
        length = cfg.manipulator_length_m
        self.tracer = Tracer(TraceParams(
            step_px=cfg.step_m * ppm, diameter_px=cfg.manipulator_diameter_m * ppm,
            max_gap_px=cfg.max_gap_m * ppm,
            max_length_px=(length * (1 + cfg.length_tolerance) + cfg.marker_diameter_m
                           + cfg.max_gap_m) * ppm,
            end_zone_px=length * (1 - cfg.length_tolerance) * ppm - 2 * cfg.step_m * ppm,
            min_contrast=cfg.min_contrast, dark=cfg.foreground == 'dark', exclusion_px=excl))
        self.marker = None
        if cfg.marker_color != 'none':
            self.marker = MarkerFinder(cfg.marker_color, cfg.marker_diameter_m * ppm,
                                       cfg.marker_hue_tolerance_deg, cfg.marker_min_saturation,
                                       cfg.marker_min_value)
        self.gate = TipGate(cfg.max_tip_jump_m, cfg.max_tip_speed_m_s, cfg.confirm_frames)

    # --- per frame ----------------------------------------------------------------------
    def track(self, image: np.ndarray, stamp_s: float | None = None) -> TrackResult:
        """Measure one frame and apply the temporal checks."""
        t0 = time.perf_counter()
        stamp = time.time() if stamp_s is None else float(stamp_s)
        res = self.measure(image)
        res.stamp_s = stamp
        state, why = self.gate.update(res.tip_m if res.ok else None, stamp)
        if res.ok and state != TRACKING:
            res.ok, res.reason = False, why
        res.state = state if res.ok or state == ACQUIRING else LOST
        if not res.ok:
            res.tip_m = res.backbone_m = None
        res.duration_s = time.perf_counter() - t0
        return res

    def reset(self) -> None:
        self.gate.reset()

    def _lost(self, why: str, trace: Trace | None = None) -> TrackResult:
        return TrackResult(False, LOST, why, trace=trace)

    def measure(self, image: np.ndarray) -> TrackResult:
        """One frame on its own (no temporal checks)."""
        problem = self._check_frame(image)
        if problem:
            return self._lost(problem)
        cfg = self.cfg
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        trace = self.tracer.trace(gray, self.base_px, self.direction_px)
        if trace.stop == 'left image':
            return self._lost('manipulator runs out of the image', trace)
        if len(trace.points_px) < 2:
            return self._lost('manipulator not found at the base point', trace)
        pts = self.cal.pixels_to_plane(trace.points_px)
        pts[0] = self.base_xz
        step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        bridged = float(np.sum(step[~trace.measured[1:]]))
        length_nominal = cfg.manipulator_length_m
        tol = cfg.length_tolerance * length_nominal
        if self.marker is not None:
            return self._with_marker(image, trace, pts, bridged, tol)
        if trace.end_px is None:
            return self._lost(f'tip end not found: {trace.end_problem or trace.stop}', trace)
        problem = self._end_not_square(trace)
        if problem:
            return self._lost(problem, trace)
        tip = self.cal.pixels_to_plane(trace.end_px[None])[0]
        path = np.vstack([pts, tip])
        length = _polyline_length(path)
        if abs(length - length_nominal) > tol:
            return self._lost(f'traced length {1000 * length:.1f} mm, expected '
                              f'{1000 * length_nominal:.1f} +- {1000 * tol:.1f} mm', trace)
        return self._result(tip, path, length, bridged, trace, trace.end_px, False)

    def _end_not_square(self, trace: Trace) -> str:
        """The three end crossings must lie on a face square to the axis, in the plane."""
        ends = self.cal.pixels_to_plane(trace.end_lines_px)
        back = self.cal.pixels_to_plane((trace.end_px - 2.0 * trace.end_direction)[None])[0]
        axis = ends[1] - back
        axis /= max(np.linalg.norm(axis), 1e-12)
        spread = float(np.ptp((ends - ends[1]) @ axis))
        allowed = max(0.2 * self.cfg.manipulator_diameter_m, 1.5 / self.px_per_m)
        if spread > allowed:
            return (f'tube end is not square ({1000 * spread:.2f} mm skew): tip hidden or '
                    'cut by an edge')
        return ''

    def _with_marker(self, image: np.ndarray, trace: Trace, pts: np.ndarray, bridged: float,
                     tol: float) -> TrackResult:
        cfg = self.cfg
        hint = trace.end_px if trace.end_px is not None else trace.points_px[-1]
        hit, why = self.marker.find(image, hint)
        if hit is None:
            return self._lost(why, trace)
        bead = self.cal.pixels_to_plane(hit.centre_px[None])[0]
        dist = np.linalg.norm(pts - bead, axis=1)
        j = int(np.argmin(dist))
        if j > 0 and np.dot(pts[j] - pts[j - 1], bead - pts[j]) < 0:
            j -= 1
        path = np.vstack([pts[:j + 1], bead])
        traced = _polyline_length(pts[:j + 1])
        rest = float(np.linalg.norm(bead - pts[j]))
        near = cfg.step_m + cfg.manipulator_diameter_m
        expected = cfg.manipulator_length_m + cfg.marker_offset_m
        complete = rest <= near
        if complete:
            length = traced + rest
            if abs(length - expected) > tol:
                return self._lost(f'marker is {1000 * length:.1f} mm along the backbone, '
                                  f'expected {1000 * expected:.1f} +- {1000 * tol:.1f} mm', trace)
        elif rest > expected - traced + tol:
            return self._lost(f'marker is {1000 * rest:.1f} mm from the visible backbone: '
                              'out of reach', trace)
        tangent = bead - path[-2]
        tangent = tangent / max(np.linalg.norm(tangent), 1e-12)
        tip = bead - cfg.marker_offset_m * tangent
        path[-1] = tip
        length = _polyline_length(path) if complete else None
        res = self._result(tip, path if complete else None, length, bridged, trace,
                           hit.centre_px, True)
        res.extra['marker_area_ratio'] = hit.area_ratio
        return res

    def _result(self, tip_xz: np.ndarray, path_xz: np.ndarray | None, length: float | None,
                bridged: float, trace: Trace, tip_px: np.ndarray, marker: bool) -> TrackResult:
        reach = self.cfg.manipulator_length_m * (1 + self.cfg.length_tolerance) \
            + abs(self.cfg.marker_offset_m)
        if np.linalg.norm(tip_xz - self.base_xz) > reach:
            return self._lost('tip farther from the base than the manipulator is long', trace)
        tip = np.array([tip_xz[0], 0.0, tip_xz[1]])
        backbone = None
        if path_xz is not None:
            xz = resample(path_xz, self.cfg.backbone_points)
            backbone = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
        return TrackResult(True, TRACKING, tip_m=tip, backbone_m=backbone, length_m=length,
                           bridged_m=bridged, used_marker=marker, tip_px=np.asarray(tip_px),
                           trace=trace)

    def _check_frame(self, image: np.ndarray) -> str:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            return 'bad frame: expected an 8-bit image'
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            return f'bad frame: expected grey or 3-channel colour, got shape {image.shape}'
        h, w = image.shape[:2]
        if (w, h) != (self.cal.width, self.cal.height):
            return (f'frame is {w}x{h} but the calibration is for '
                    f'{self.cal.width}x{self.cal.height}')
        if self.marker is not None and image.ndim == 2:
            return 'bad frame: the marker needs a colour image'
        return ''

"""Tip and backbone of the manipulator from one camera frame, in scan_base metres.

:class:`BackboneTracker` combines the walk along the tube (:mod:`.tracer`), the optional
coloured tip marker (:mod:`.marker`) and the calibration (:mod:`.calibration`), and checks
every result for plausibility before it is reported:

* the traced path from the base to the tip must be as long as the manipulator
  (``manipulator_length_m`` within ``length_tolerance``), since the backbone does not
  stretch: a hidden tip or a walk onto something else shows up as a wrong length;
* without a marker, the tube's end face must be square to its axis (an occluder's edge
  across the tube is not its end);
* with a marker, the marker must lie on the traced backbone or on its continuation at
  most ``max_gap_m`` beyond the traced end; the tip is the marker's centre moved by
  ``-marker_offset_m`` along the backbone fitted through the last millimetres (its
  tangent and curvature, not a chord to the nearest walk point);
* the tip may move at most ``max_tip_jump_m + max_tip_speed_m_s * dt`` between frames,
  and a new track (at start, after a loss or after a rejected jump) is reported only once
  ``confirm_frames`` consecutive frames agree.

Every measured frame gets a confidence in [0, 1]: the smallest margin left to any of the
limits above and to the image evidence (edge contrast against ``min_contrast``, width
steadiness, the part of the backbone seen); 0 is at a limit. A frame below
``min_confidence`` is lost, with the weakest factor as the reason. When any check fails
the result says ``lost`` and why; it never carries a stale tip. Nothing here imports rclpy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from scan_ros.config import setting
from scan_ros.tracking.calibration import PlaneCalibration
from scan_ros.tracking.marker import MARKER_COLORS, MarkerFinder
from scan_ros.tracking.profiles import POLARITIES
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
    foreground: str = setting('auto', 'the manipulator is darker (dark) or brighter (bright) '
                              'than the background (preferred, not required), or either, '
                              'or differs only in colour (auto)', choices=POLARITIES)
    min_contrast: float = setting(8.0, 'least contrast of the tube\'s edges against the '
                                  'background, geometric mean of the two (the weaker may '
                                  'have a third of it) [grey levels]', low=1.0, high=255.0)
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
    min_confidence: float = setting(
        0.1, 'frames with a lower confidence (0: at a plausibility limit, 1: far from all) '
        'are reported lost', low=0.0, high=1.0)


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
    confidence: float = 0.0                  # 0-1, see the module docs (0 when not measured)
    factors: dict = field(default_factory=dict)   # confidence factor name -> 0-1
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


def _arc_lengths(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


@dataclass
class Placement:
    """Where a point lies along a backbone (plane metres)."""

    s_m: float                     # arc length of its foot point from the base
    beyond_m: float                # how far past the traced end it lies (0 if not)
    lateral_m: float               # signed distance from the backbone
    tangent: np.ndarray            # unit tangent of the fitted backbone there
    curvature_vector: np.ndarray   # second derivative of the fitted backbone there [1/m]


MAX_CURVATURE_PER_STEP = 0.12     # rad of bend per walk step: above any real bend


def place_on_backbone(points: np.ndarray, s: np.ndarray, target: np.ndarray,
                      step_m: float, span_m: float = 0.005) -> Placement:
    """Fit the backbone near ``target`` and find the target's foot point on the fit.

    The backbone ``points`` (k, 2) at arc lengths ``s`` is fitted by a quadratic in s over
    the ``span_m`` before the target (or before the traced end when the target lies past
    it); the tangent and curvature there carry a marker's offset to the tip along the
    backbone instead of along a chord between two noisy walk points.
    """
    seg = np.diff(points, axis=0)
    seg_len = np.maximum(np.linalg.norm(seg, axis=1), 1e-12)
    u = np.clip(np.einsum('ij,ij->i', target - points[:-1], seg) / seg_len ** 2, 0.0, 1.0)
    feet = points[:-1] + u[:, None] * seg
    i = int(np.argmin(np.linalg.norm(feet - target, axis=1)))
    s_foot = float(s[i] + u[i] * (s[i + 1] - s[i]))
    s_end = float(s[-1])
    centre = min(s_foot, s_end)
    sel = (s >= centre - span_m) & (s <= centre + 0.5 * span_m)
    if s_foot >= s_end - 1e-12:
        # the last point before a gap or the end is half cut by the occluder or the end
        # face: extrapolate from the ones before it
        sel &= s < s_end - 0.5 * step_m
    if np.count_nonzero(sel) < 4:
        sel = np.zeros(len(s), bool)
        sel[np.argsort(np.abs(s - centre))[:min(4, len(s))]] = True
    ss, pp = s[sel] - centre, points[sel]
    deg = 2 if np.ptp(ss) > 2.5 * step_m else 1
    coef = np.polyfit(ss, pp, deg)                   # (deg + 1, 2)
    for _ in range(2):
        # a point skewed by an occluder's edge or the end face must not bend the fit
        res = np.linalg.norm(pp - np.column_stack([np.polyval(coef[:, k], ss)
                                                   for k in range(2)]), axis=1)
        worst = int(np.argmax(res))
        rest = np.delete(res, worst)
        if len(ss) <= deg + 3 or res[worst] <= max(4.0 * np.sqrt(np.mean(rest ** 2)),
                                                   0.05 * step_m):
            break
        ss, pp = np.delete(ss, worst), np.delete(pp, worst, axis=0)
        coef = np.polyfit(ss, pp, deg)
    if deg == 2:
        # no bend sharper than the manipulator's (about 4 rad over its length) is real
        acc = 2.0 * coef[0]
        limit = MAX_CURVATURE_PER_STEP / step_m
        if np.linalg.norm(acc) > limit:
            coef[0] *= limit / np.linalg.norm(acc)
    der = coef[:-1] * np.arange(deg, 0, -1)[:, None]   # (np.polyder is 1-D only)
    r0 = np.array([np.polyval(coef[:, k], 0.0) for k in range(2)])
    t0 = np.array([np.polyval(der[:, k], 0.0) for k in range(2)])
    t0 /= max(np.linalg.norm(t0), 1e-12)
    acc = 2.0 * coef[0] if deg == 2 else np.zeros(2)
    beyond = 0.0
    if s_foot >= s_end - 1e-12:
        # past the traced end: go along the fitted curve to the target's foot
        beyond = max(0.0, float(np.dot(target - r0, t0)))
        r0 = r0 + t0 * beyond + 0.5 * acc * beyond ** 2
        t0 = t0 + acc * beyond
        t0 /= max(np.linalg.norm(t0), 1e-12)
        s_foot = s_end + beyond
    normal = np.array([-t0[1], t0[0]])
    lateral = float(np.dot(target - r0, normal))
    # curvature vector: the part of the second derivative normal to the tangent
    curv = normal * float(np.dot(acc, normal))
    return Placement(s_foot, beyond, lateral, t0, curv)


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
            min_contrast=cfg.min_contrast, polarity=cfg.foreground, exclusion_px=excl))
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

    def _lost(self, why: str, trace: Trace | None = None, factors: dict | None = None
              ) -> TrackResult:
        res = TrackResult(False, LOST, why, trace=trace)
        if factors:
            res.factors = factors
            res.confidence = max(0.0, min(factors.values()))
        return res

    def measure(self, image: np.ndarray) -> TrackResult:
        """One frame on its own (no temporal checks)."""
        problem = self._check_frame(image)
        if problem:
            return self._lost(problem)
        cfg = self.cfg
        trace = self.tracer.trace(image, self.base_px, self.direction_px,
                                  find_end=self.marker is None)
        if trace.stop == 'left image':
            return self._lost('manipulator runs over the image border', trace)
        if len(trace.points_px) < 2:
            return self._lost('manipulator not found at the base point', trace)
        pts = self.cal.pixels_to_plane(trace.points_px)
        pts[0] = self.base_xz
        step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        bridged = float(np.sum(step[~trace.measured[1:]]))
        factors = self._image_factors(trace, bridged, _polyline_length(pts))
        if self.marker is not None:
            return self._with_marker(image, trace, pts, bridged, factors)
        if trace.end_px is None:
            return self._lost(f'tip end not found: {trace.end_problem or trace.stop}', trace)
        factors['end_contrast'] = self._contrast_factor(trace.end_contrast)
        tip, axis, problem = self._end_face(trace, factors)
        if problem:
            return self._lost(problem, trace, factors)
        # the last walk points past the end face (their strips overlapped the end) are not
        # backbone; only those near the end (a curl brings the tube's middle round again)
        before = (pts - tip) @ axis < -0.25 * cfg.step_m
        near_end = np.linalg.norm(pts - tip, axis=1) < 2.0 * cfg.manipulator_diameter_m
        before |= ~near_end
        before[0] = True
        path = np.vstack([pts[before], tip])
        length = _polyline_length(path)
        problem = self._length_problem(length, factors, 'traced length')
        if problem:
            return self._lost(problem, trace, factors)
        return self._result(tip, path, length, bridged, trace, trace.end_px, False, factors)

    # --- confidence ---------------------------------------------------------------------
    def _contrast_factor(self, contrast: float) -> float:
        """0 at ``min_contrast``, 1 from three times it on."""
        m = self.cfg.min_contrast
        return float(np.clip((contrast - m) / (2.0 * m), 0.0, 1.0))

    def _image_factors(self, trace: Trace, bridged: float, length: float) -> dict:
        """Confidence factors of the walk itself (each 0-1)."""
        out = {}
        if trace.contrasts:
            out['edge_contrast'] = self._contrast_factor(float(np.percentile(trace.contrasts,
                                                                             20)))
        if len(trace.widths_px) >= 3:
            w = np.asarray(trace.widths_px)
            spread = float(np.std(w) / max(np.median(w), 1e-9))
            out['width_steadiness'] = float(np.clip(1.0 - spread / 0.08, 0.0, 1.0))
        gap = self.cfg.max_gap_m
        out['seen'] = 1.0 if bridged <= 0 else float(np.clip(1.0 - bridged / max(
            gap, 1e-9), 0.0, 1.0)) if gap > 0 else 0.0
        return out

    def _length_problem(self, length: float, factors: dict, what: str) -> str:
        nominal = self.cfg.manipulator_length_m
        tol = self.cfg.length_tolerance * nominal
        factors['length'] = 1.0 - abs(length - nominal) / tol
        if abs(length - nominal) > tol:
            return (f'{what} {1000 * length:.2f} mm, expected {1000 * nominal:.2f} +- '
                    f'{1000 * tol:.2f} mm')
        return ''

    # a face's rim shows past its centre by R sin(viewing angle): 0.4 R is a camera 24 deg
    # off the end's normal, more than a bench camera's corner; beyond that it is no face
    MAX_RIM = 0.4

    def _end_face(self, trace: Trace, factors: dict) -> tuple[np.ndarray, np.ndarray, str]:
        """The end face's centre (plane x, z) from where the axial lines cross the outline.

        A flat end face square to the axis, seen a little from the side (the camera is not
        straight above every point of the plane), outlines as half an ellipse: on the line
        at ``y`` from the axis the outline lies ``c + b sqrt(1 - (y/R)^2)`` along the axis,
        ``c`` the face's centre and ``b`` how far its rim shows past it (R sin of the
        viewing angle: tenths of a millimetre at the image's edge). Fitted with a skew term
        ``k y``: a face not square to the axis (an occluder's edge cutting the tube) shows
        as skew, anything else as a poor fit; both are lost.
        """
        cfg = self.cfg
        ends = self.cal.pixels_to_plane(trace.end_lines_px)
        mid = len(ends) // 2
        back = self.cal.pixels_to_plane((trace.end_px - 2.0 * trace.end_direction)[None])[0]
        axis = ends[mid] - back
        axis /= max(np.linalg.norm(axis), 1e-12)
        normal = np.array([-axis[1], axis[0]])
        rel = ends - ends[mid]
        along, y = rel @ axis, rel @ normal
        radius = 0.5 * cfg.manipulator_diameter_m
        rim = np.sqrt(np.clip(1.0 - (y / radius) ** 2, 0.0, 1.0))
        design = np.column_stack([np.ones_like(y), rim, y])
        (c, b, k), *_ = np.linalg.lstsq(design, along, rcond=None)
        fit_rms = float(np.sqrt(np.mean((design @ np.array([c, b, k]) - along) ** 2)))
        skew = abs(float(k)) * cfg.manipulator_diameter_m
        allowed = max(0.2 * cfg.manipulator_diameter_m, 1.5 / self.px_per_m)
        fit_allowed = max(0.03 * cfg.manipulator_diameter_m, 0.7 / self.px_per_m)
        factors['end_square'] = 1.0 - skew / allowed
        factors['end_fit'] = 1.0 - fit_rms / fit_allowed
        tip = ends[mid] + c * axis
        if skew > allowed:
            return tip, axis, (f'tube end is not square ({1000 * skew:.2f} mm skew): tip '
                               'hidden or cut by an edge')
        if fit_rms > fit_allowed or not -0.15 * radius <= b <= self.MAX_RIM * radius:
            return tip, axis, (f'tube end is not a flat face ({1000 * fit_rms:.2f} mm off, rim '
                               f'{1000 * b:.2f} mm): tip hidden or cut by something')
        return tip, axis, ''

    # --- marker -------------------------------------------------------------------------
    def _with_marker(self, image: np.ndarray, trace: Trace, pts: np.ndarray, bridged: float,
                     factors: dict) -> TrackResult:
        cfg = self.cfg
        hint = trace.end_px if trace.end_px is not None else trace.points_px[-1]
        hit, why = self.marker.find(image, hint)
        if hit is None:
            return self._lost(why, trace, factors)
        factors['marker_area'] = float(np.clip(1.0 - abs(hit.area_ratio - 1.0) / 0.6, 0.0, 1.0))
        bead = self.cal.pixels_to_plane(hit.centre_px[None])[0]
        seen = pts[trace.measured]
        if len(seen) < 3:
            return self._lost('too little backbone seen to place the marker', trace, factors)
        s_seen = _arc_lengths(pts)[trace.measured]
        place = place_on_backbone(seen, s_seen, bead, cfg.step_m)
        radius = 0.5 * cfg.marker_diameter_m
        gap = max(0.0, place.beyond_m - radius)
        factors['marker_gap'] = 1.0 - gap / max(cfg.max_gap_m, 1e-9) if cfg.max_gap_m > 0 \
            else (1.0 if gap == 0 else 0.0)
        if gap > cfg.max_gap_m:
            return self._lost(f'marker is {1000 * gap:.1f} mm beyond the traced backbone '
                              f'(at most max_gap_m {1000 * cfg.max_gap_m:.1f} mm is trusted)',
                              trace, factors)
        lateral_allowed = 0.5 * cfg.manipulator_diameter_m
        factors['marker_on_axis'] = 1.0 - abs(place.lateral_m) / lateral_allowed
        if abs(place.lateral_m) > lateral_allowed:
            return self._lost(f'marker is {1000 * abs(place.lateral_m):.2f} mm beside the '
                              'backbone', trace, factors)
        # along the fitted backbone from the marker's centre to the tip
        d = -cfg.marker_offset_m
        tip = bead + place.tangent * d + 0.5 * place.curvature_vector * d * d
        s_tip = place.s_m + d
        problem = self._length_problem(s_tip, factors, 'marker places the tip at')
        if problem:
            return self._lost(problem, trace, factors)
        near = cfg.step_m + cfg.manipulator_diameter_m
        complete = gap <= near and bridged <= cfg.max_gap_m
        path = None
        if complete:
            s_all = _arc_lengths(pts)
            path = np.vstack([pts[s_all < s_tip - 0.25 * cfg.step_m], tip])
        res = self._result(tip, path, s_tip if complete else None, bridged, trace,
                           hit.centre_px, True, factors)
        res.extra['marker_area_ratio'] = hit.area_ratio
        res.extra['marker_gap_m'] = gap
        return res

    def _result(self, tip_xz: np.ndarray, path_xz: np.ndarray | None, length: float | None,
                bridged: float, trace: Trace, tip_px: np.ndarray, marker: bool,
                factors: dict) -> TrackResult:
        reach = self.cfg.manipulator_length_m * (1 + self.cfg.length_tolerance) \
            + abs(self.cfg.marker_offset_m)
        if np.linalg.norm(tip_xz - self.base_xz) > reach:
            return self._lost('tip farther from the base than the manipulator is long', trace,
                              factors)
        confidence = float(max(0.0, min(factors.values()))) if factors else 1.0
        if confidence < self.cfg.min_confidence:
            weakest = min(factors, key=factors.get)
            return self._lost(f'confidence {confidence:.2f} below min_confidence '
                              f'{self.cfg.min_confidence:.2f} ({weakest})', trace, factors)
        tip = np.array([tip_xz[0], 0.0, tip_xz[1]])
        backbone = None
        if path_xz is not None:
            xz = resample(path_xz, self.cfg.backbone_points)
            backbone = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
        return TrackResult(True, TRACKING, tip_m=tip, backbone_m=backbone, length_m=length,
                           bridged_m=bridged, used_marker=marker, tip_px=np.asarray(tip_px),
                           trace=trace, confidence=confidence, factors=factors)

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

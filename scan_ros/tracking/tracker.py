"""Tip and backbone of the manipulator from one camera frame, in scan_base metres.

:class:`BackboneTracker` walks along the tube from the base point (:mod:`.tracer`), fits
one smooth curve of the manipulator's known length to what the walk saw
(:mod:`.centreline`) and takes the curve's end as the tip, moved across onto the tube's
axis where two cross profiles just before the tip agree on where it is. If the result of
that walk fails a check below, a second walk that keeps the width the tube is seen to have
(:mod:`.seen_width_walk`) is fitted and checked the same way, and taken if it passes; if
that fails too, two walks that search whole arcs segment by segment (:mod:`.arc_search`)
are tried in turn, and their result must also have the tube found on the fitted axis at
the tip by two cross profiles (within ``TIP_ON_AXIS`` of the diameter), with the end check's
lines along the tube ending within ``ARC_END_SPREAD`` diameters of each other: their points
are placed less precisely, and a curve that leaves the tube sideways at the tip, or crosses
something that ends there, can pass the end check by itself. Without a marker, a frame
none of the walks gives a confirmed tip for gets one more try (``whole_curve_fit``): one
curve of the manipulator's length fitted to the whole tube at once (:mod:`.curve_search`),
its tip checked and confirmed as an arc walk's. Without a marker a profile
walk's tip is taken only when it is confirmed (``_tip_confirmed``: on the axis, a square
end face, or both, by how strongly the walk's own evidence says it followed the tube), or
when another walk reaches it too. It checks every result before it is reported:

* the walk must have seen the tube to within ``max_end_gap_m`` of the tip, with at most
  ``max_gap_m`` hidden on the way, and the fitted curve must follow what it saw (no point
  kept further than a fraction of the diameter from it);
* without a marker, the tube must end on the fitted axis within ``end_tolerance_m`` of
  where its length puts the tip (:mod:`.endface`): a tube running on is another object or a
  wrong curve, a tube stopping short has its tip hidden or cut;
* with a marker, the marker must lie on the fitted axis (within the tube's radius), whole,
  at most ``max_gap_m`` beyond the last point the walk saw, and where the length puts it
  (``marker_offset_m`` from the tip, within ``end_tolerance_m`` or 3 % of the length,
  whichever is more); the tip is the marker's centre moved by ``-marker_offset_m`` along
  the fitted curve's tangent at the marker;
* the tip may move at most ``max_tip_jump_m + max_tip_speed_m_s * dt`` between frames,
  and a new track (at start, after a loss or after a rejected jump) is reported only once
  ``confirm_frames`` consecutive frames agree.

Every measured frame gets a confidence in [0, 1]: the smallest margin left to any of the
limits above and to the image evidence (edge contrast against ``min_contrast``, the share
of the backbone seen, how closely the curve follows the walk); 0 is at a limit. A frame
below ``min_confidence`` is lost, with the weakest factor as the reason. When any check
fails the result says ``lost`` and why; it never carries a stale tip. Nothing here imports
rclpy.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from scan_ros.config import setting
from scan_ros.tracking.arc_search import CENTRES as ARC_CENTRES
from scan_ros.tracking.arc_search import ArcSearchTracer
from scan_ros.tracking.calibration import PixelScale, PlaneCalibration
from scan_ros.tracking.centreline import Centreline
from scan_ros.tracking.curve_search import CurveSearch
from scan_ros.tracking.endface import check_end
from scan_ros.tracking.marker import (
    MARKER_COLORS,
    MARKER_SHAPES,
    MarkerFinder,
    bead_seen_part,
    camera_pose_for_dot,
    dot_in_plane,
)
from scan_ros.tracking.profiles import ANCHORED, BAND, PAIR, POLARITIES, SINGLE
from scan_ros.tracking.seen_width_walk import SeenWidthTracer
from scan_ros.tracking.stats import median, percentile
from scan_ros.tracking.tracer import Trace, TraceParams, Tracer

TRACKING, ACQUIRING, LOST = 'tracking', 'acquiring', 'lost'


@dataclass
class TrackerConfig:
    """Tracking settings (metres, seconds); a camera_node parameter each."""

    manipulator_length_m: float = setting(
        0.038, 'flexible length of the manipulator, base point to tip (the tip is the fitted '
        'centreline this far from the base point) [m]', low=0.005, high=0.5)
    manipulator_diameter_m: float = setting(
        0.0032, 'outer diameter of the manipulator [m]', low=0.0003, high=0.02)
    base_x_m: float = setting(0.0, 'x of the base point (where the flexible part starts) [m]',
                              low=-0.5, high=0.5)
    base_z_m: float = setting(0.005, 'z of the base point: the top of the 5 mm robot base [m]',
                              low=-0.5, high=0.5)
    end_tolerance_m: float = setting(
        0.0005, 'the tube end must be seen this close to where the manipulator\'s length '
        'puts it (a marker: this or 3 % of the length, whichever is more) [m]',
        low=0.0001, high=0.01)
    max_end_gap_m: float = setting(
        0.0025, 'longest stretch before the tip the walk may leave unseen (a painted marker, '
        'glare at the end) [m]', low=0.0, high=0.02)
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
                                       '45 % of its area is not trusted) [m]',
                                       low=0.0005, high=0.02)
    marker_offset_m: float = setting(0.0, 'marker centre beyond the tip along the tip axis [m]',
                                     low=-0.02, high=0.02)
    marker_shape: str = setting(
        'flat', 'what the marker is, which says where its centre is seen: flat (a disc or '
        'sticker seen whole, centred where it is; the simulated camera draws one), dot '
        '(painted on the tube\'s side facing the camera: seen a tube radius nearer the '
        'camera, moved back into the bending plane when the calibration has the camera\'s '
        'intrinsics), bead (a ball centred on the axis: the tube hides its part behind the '
        'end face, and its seen centre is moved back by what that hides)',
        choices=MARKER_SHAPES)
    marker_camera_distance_m: float = setting(
        0.0, 'distance from the camera\'s lens to the bending plane, measured on the bench '
        '(a ruler will do: 5 % off leaves 5 % of the correction); with a painted dot '
        '(marker_shape dot) and a calibration without the camera\'s intrinsics it places '
        'the camera, whose view of the dot on the tube\'s surface moves it by up to a few '
        'tenths of a millimetre; 0 = not measured (not needed with intrinsics) [m]',
        low=0.0, high=5.0)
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
    whole_curve_fit: bool = setting(
        True, 'without a marker, when no walk gives a confirmed tip: fit one curve of the '
        'manipulator\'s length to the whole tube in the image and check its tip the same way '
        '(a few tenths of a second of one core per such frame; false: such a frame is lost '
        'at once)')


@dataclass
class TrackResult:
    """One frame's measurement. ``tip_m``/``backbone_m`` are None unless ``ok``."""

    ok: bool
    state: str
    reason: str = ''
    stamp_s: float = 0.0
    tip_m: np.ndarray | None = None          # (3,) in scan_base
    backbone_m: np.ndarray | None = None     # (k, 3) base to tip, None if partly unseen
    length_m: float | None = None            # length of the published backbone
    bridged_m: float = 0.0                   # length of backbone coasted over (hidden)
    used_marker: bool = False
    tip_px: np.ndarray | None = None
    trace: Trace | None = None
    duration_s: float = 0.0
    confidence: float = 0.0                  # 0-1, see the module docs (0 when not measured)
    factors: dict = field(default_factory=dict)   # confidence factor name -> 0-1
    extra: dict = field(default_factory=dict)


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


# the confidence factors that say whether a walk followed the tube (see _tip_confirmed)
PATH_FACTORS = ('edge_contrast', 'width_steadiness', 'seen', 'fit', 'fit_kept', 'end_seen')

# trust of a walk point in the curve fit, by how its profile placed it
KIND_WEIGHT = {PAIR: 1.0, ANCHORED: 0.6, SINGLE: 0.4, BAND: 0.3}


class BackboneTracker:
    """Measures tip and backbone in frames of one calibrated camera."""

    FIT_LIMIT = 0.12          # points kept by the fit lie within this share of D of it
    FIT_TRIM = 0.4            # walk points this share of D before the tip are not fitted
    SEEN_LEAST = 0.6          # the walk must have seen this share of the length
    MAX_CURVATURE_M = 150.0   # sharpest bend the walk follows [rad/m] (215 deg/38 mm: 100)
    MARKER_ALONG = 0.03       # the marker within this share of the length of where it must be
    RECENTRE_AGREE = 0.1      # the two profiles at the tip agree within this share of D
    TIP_ON_AXIS = 0.15        # a tip on the tube's axis: the axis this close to it [D]
    CONFIRM_CONFIDENCE = 0.3  # a walk's path evidence below this: its tip needs the other
    CONFIRM_STRONG = 0.5      # ... below this: on the axis and a square end; else either
    WALKS_AGREE = 0.15        # two walks' tips this close agree [D]
    ARC_END_SPREAD = 0.5      # an arc walk's end lines end at most this far apart [D]
    END_SQUARE = 0.07         # the end face's lines end this close together: square [D]
    WHOLE_END = 0.5           # the whole-curve fit's end face within this share of
                              # end_tolerance_m of its length
    WHOLE_SEEN = 0.5          # ... and its confidence factors seen and end_seen this high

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
        self.scale = PixelScale(calibration)
        diameter = cfg.manipulator_diameter_m
        reach = length + cfg.end_tolerance_m + 0.5 * cfg.manipulator_diameter_m
        if cfg.marker_color != 'none':
            reach = max(reach, length + cfg.marker_offset_m + 0.5 * cfg.marker_diameter_m)
        params = TraceParams(
            step_px=cfg.step_m * ppm, diameter_px=diameter * ppm,
            max_gap_px=cfg.max_gap_m * ppm, max_length_px=(reach + cfg.step_m) * ppm,
            end_zone_px=(length - cfg.max_end_gap_m) * ppm,
            min_contrast=cfg.min_contrast, polarity=cfg.foreground, exclusion_px=excl,
            max_curvature_px=self.MAX_CURVATURE_M / ppm,
            width_px=lambda x, y, dx, dy: self.scale.width_px(diameter, x, y, dx, dy))
        # the walks in the order they are tried (see measure)
        self.tracer = Tracer(params)
        self.walks = (self.tracer, SeenWidthTracer(params))
        self.arc_walks = tuple(ArcSearchTracer(params, centre) for centre in ARC_CENTRES)
        self.curve_search = CurveSearch(
            self.arc_walks[0], calibration, base, math.atan2(*self.direction_px_plane[::-1]),
            length, diameter, self.MAX_CURVATURE_M, cfg.min_contrast, cfg.step_m,
            self.tracer.profiler)
        self.marker = None
        # where a marker's seen centre lies from its centre on the axis (see _marker_centre)
        self.bead_shift_m, seen_share = 0.0, 1.0
        self.camera_pose = None
        if cfg.marker_color != 'none':
            if cfg.marker_shape == 'bead':
                self.bead_shift_m, seen_share = bead_seen_part(
                    0.5 * cfg.marker_diameter_m, 0.5 * diameter, cfg.marker_offset_m)
            elif cfg.marker_shape == 'dot':
                self.camera_pose = camera_pose_for_dot(calibration,
                                                       cfg.marker_camera_distance_m)
            self.marker = MarkerFinder(cfg.marker_color, cfg.marker_diameter_m * ppm,
                                       cfg.marker_hue_tolerance_deg, cfg.marker_min_saturation,
                                       cfg.marker_min_value, max(seen_share, 0.05))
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
        """One frame on its own (no temporal checks).

        The walk with the calibrated width goes first; if what it saw does not pass every
        check, or its tip is not confirmed (:meth:`_tip_confirmed`), the walk that keeps
        the tube's seen width is tried, then the arc-search walks; the first result that
        passes every check and is confirmed is taken (the same fit and checks judge every
        walk; an arc walk's tip must be on the axis). A profile walk's unconfirmed tip is
        taken when another walk's checked tip, the other profile walk's or an arc walk's,
        lies at the same place (:meth:`_walks_agree`). Without a marker, a frame no walk
        gives a confirmed tip for is tried with the whole-curve fit (:meth:`_by_whole_curve`,
        also a witness for such a tip); a frame that fails that too is lost with the first
        walk's reason.
        """
        problem = self._check_frame(image)
        if problem:
            return self._lost(problem)
        results = []
        for walk in self.walks:
            res = self._from_trace(image, walk.trace(image, self.base_px, self.direction_px))
            if res.ok and self._tip_confirmed(res):
                return res
            results.append(res)
        passed = [r for r in results if r.ok]
        if len(passed) == 2 and self._walks_agree(*passed):
            return passed[0]
        arcs, others = self._by_arcs(image)
        if arcs is not None:
            return arcs
        for res in passed:
            if any(self._walks_agree(res, other) for other in others):
                return res
        whole = self._by_whole_curve(image)
        if whole is not None:
            # a profile walk's tip at the same place is placed more precisely
            return next((r for r in passed if self._walks_agree(r, whole)), whole)
        if passed:
            return self._unconfirmed(passed)
        return results[0]

    def _by_whole_curve(self, image: np.ndarray) -> TrackResult | None:
        """Without a marker, when no walk gave a confirmed tip: the curve of the
        manipulator's length fitted to the whole tube at once (:mod:`.curve_search`), its
        traces judged as an arc walk's are (:meth:`_arc_confirmed`), with the end face
        seen within ``WHOLE_END`` of ``end_tolerance_m`` of where the length puts the tip
        (on the tune split the fit's tip error grows with that offset: at most 0.27 mm up
        to 0.2 mm, 0.4 - 0.6 mm at 0.4 mm), and the tube seen on the way
        and up to the tip with the confidence factors ``seen`` and ``end_seen`` at least
        ``WHOLE_SEEN`` (the fit is for a tube that is plainly visible: one that bridged
        most of ``max_gap_m`` followed the grid lines of a cutting mat to a tip 2.3 mm off
        on a stressed tune frame); None if none passes."""
        if self.marker is not None or not self.cfg.whole_curve_fit:
            return None
        limit = self.WHOLE_END * self.cfg.end_tolerance_m
        for trace in self.curve_search.traces(image):
            res = self._from_trace(image, trace)
            if self._arc_confirmed(res) and abs(res.extra['end_offset_m']) <= limit and \
                    min(res.factors.get('seen', 1.0), res.factors.get('end_seen', 1.0)) >= \
                    self.WHOLE_SEEN:
                res.extra['walk'] = 'whole_curve'
                return res
        return None

    def _arc_confirmed(self, res: TrackResult) -> bool:
        """An arc walk's (or the whole-curve fit's) checked result whose tip stands: with
        a marker always, else the tube found on the fitted axis at the tip and the end
        check's lines ending within ``ARC_END_SPREAD`` diameters of each other."""
        return res.ok and (res.used_marker or (bool(res.extra.get('tip_on_axis')) and
                                               self._end_spread(res) <= self.ARC_END_SPREAD))

    def _tip_confirmed(self, res: TrackResult) -> bool:
        """Whether a profile walk's checked tip stands on its own. With a marker always
        (the marker's own checks place it). Without one, two witnesses at the tip: the
        tube found on the fitted axis by two cross profiles (within ``TIP_ON_AXIS`` of the
        diameter), and a square end face (the end check's three lines along the tube see
        it end within ``END_SQUARE`` of the diameter of each other: all on the tube across
        its width, the curve along its axis). How many are needed goes by the evidence
        that the walk followed the tube on the way (the smallest of its ``PATH_FACTORS``,
        not those of the end face, which only say how well the end confirms the length):
        from ``CONFIRM_STRONG`` on one, from ``CONFIRM_CONFIDENCE`` on both, below it
        none will do. An unconfirmed tip needs another walk (the other profile walk or an
        arc walk) to reach the same place (:meth:`_walks_agree`). A curve that leaves the
        tube sideways at the tip passes the end check by itself, a walk placed off the axis
        (along a highlight or a rim) shows no tube pair at the tip, and a walk diverted
        along a crossing rod or cable strays from its smooth curve and can end at the rod's
        own cut end."""
        return not self._unconfirmed_why(res)

    def _unconfirmed_why(self, res: TrackResult) -> str:
        """Why :meth:`_tip_confirmed` does not confirm the tip ('' if it does)."""
        if res.used_marker:
            return ''
        path = min((v for k, v in res.factors.items() if k in PATH_FACTORS), default=0.0)
        square = self._end_spread(res) <= self.END_SQUARE
        on_axis = bool(res.extra.get('tip_on_axis'))
        if path < self.CONFIRM_CONFIDENCE:
            return (f'the walk followed the tube with confidence below '
                    f'{self.CONFIRM_CONFIDENCE:.2f}')
        if path >= self.CONFIRM_STRONG and (on_axis or square):
            return ''
        if on_axis and square:
            return ''
        if not on_axis:
            return 'the tube is not found on the fitted axis there'
        return (f'the end face is not seen square across the tube (the walk followed it '
                f'with confidence below {self.CONFIRM_STRONG:.2f})')

    def _end_spread(self, res: TrackResult) -> float:
        """How far apart the end check's lines along the tube saw it end [D]."""
        ends = res.extra.get('end_lines_m')
        if not ends:
            return np.inf
        return (max(ends) - min(ends)) / self.cfg.manipulator_diameter_m

    def _walks_agree(self, a: TrackResult, b: TrackResult) -> bool:
        """Two walks' tips within ``WALKS_AGREE`` diameters of each other."""
        gap = float(np.linalg.norm(a.tip_m - b.tip_m))
        return gap <= self.WALKS_AGREE * self.cfg.manipulator_diameter_m

    def _unconfirmed(self, passed: list[TrackResult]) -> TrackResult:
        """Lost: a profile walk's tip passed every check but is not confirmed."""
        first = passed[0]
        if len(passed) == 2:
            gap = float(np.linalg.norm(passed[0].tip_m - passed[1].tip_m))
            why = f'the two walks\' tips are {1000 * gap:.2f} mm apart'
        else:
            why = self._unconfirmed_why(first) + ', and no other walk reaches the tip'
        return self._lost(f'the tip is not confirmed: {why}', first.trace, first.factors)

    def _by_arcs(self, image: np.ndarray) -> tuple[TrackResult | None, list[TrackResult]]:
        """The first arc-search walk's result that passes every check, with the tip
        confirmed on the tube's axis by cross profiles and the end face seen across the
        tube (the end lines within ``ARC_END_SPREAD`` of the diameter of each other; their
        points are placed less precisely than the profile walks', and a curve that leaves
        the tube sideways at the tip, or crosses something that ends there, can pass the
        end check by itself), or None; and the arc results that pass every check but
        these (witnesses for a profile walk's tip, see :meth:`measure`)."""
        others = []
        for walk in self.arc_walks:
            res = self._from_trace(image, walk.trace(image, self.base_px, self.direction_px))
            if self._arc_confirmed(res):
                return res, others
            if res.ok:
                others.append(res)
        return None, others

    def _from_trace(self, image: np.ndarray, trace: Trace, confirm_tip: bool = False
                    ) -> TrackResult:
        """The tip and backbone from one walk's points, checked (see the module docs).
        ``confirm_tip``: without a marker, the tube must be found on the fitted axis at the
        tip by two cross profiles (within ``TIP_ON_AXIS`` of the diameter)."""
        cfg = self.cfg
        length, diameter = cfg.manipulator_length_m, cfg.manipulator_diameter_m
        if trace.stop == 'left image':
            return self._lost('manipulator runs over the image border', trace)
        if len(trace.points_px) < 3 or not trace.measured[1:].any():
            return self._lost('manipulator not found at the base point', trace)
        pts = self.cal.pixels_to_plane(trace.points_px)
        pts[0] = self.base_xz
        s_walk = _arc_lengths(pts)
        seen = trace.measured.copy()
        seen[0] = False
        last_seen = float(s_walk[np.flatnonzero(seen)[-1]])
        step = np.diff(s_walk)
        hidden = ~trace.measured[1:] & (s_walk[1:] <= length)
        bridged = float(np.sum(step[hidden]))
        factors = self._image_factors(trace, bridged)
        if last_seen < self.SEEN_LEAST * length:
            return self._lost(f'the tube is seen only {1000 * last_seen:.1f} mm along its '
                              f'{1000 * length:.1f} mm', trace, factors)
        curve, problem = self._fit(pts, s_walk, seen, trace, factors)
        if problem:
            return self._lost(problem, trace, factors)
        # how far before the tip the walk stopped seeing the tube
        s_last, _ = curve.feet(pts[seen], s_walk[seen])
        end_gap = max(0.0, length - float(np.max(s_last)))
        if self.marker is not None:
            # the marker is the evidence at the tip: how far before it the walk stopped
            # is checked against max_gap_m there
            return self._with_marker(image, trace, curve, float(np.max(s_last)), bridged,
                                     factors)
        if cfg.max_end_gap_m > 0:
            factors['end_seen'] = 1.0 - end_gap / cfg.max_end_gap_m
        if end_gap > cfg.max_end_gap_m:
            return self._lost(f'the tube is not seen in the last {1000 * end_gap:.1f} mm '
                              'before the tip', trace, factors)
        end = check_end(image, self.cal, curve, diameter, before_m=max(2.0 * diameter,
                        end_gap + diameter), after_m=1.2 * diameter,
                        tolerance_m=cfg.end_tolerance_m, min_contrast=cfg.min_contrast)
        factors['end_contrast'] = self._contrast_factor(end.contrast)
        if end.end_m is not None:
            factors['end_position'] = 1.0 - abs(end.end_m - length) / cfg.end_tolerance_m
        if end.problem:
            return self._lost(end.problem, trace, factors)
        lateral = self._lateral_at_tip(image, curve)
        on_axis = lateral is not None and abs(lateral) <= self.TIP_ON_AXIS * diameter
        if confirm_tip and not on_axis:
            return self._lost('the tube is not found on the fitted axis at the tip', trace,
                              factors)
        res = self._result(curve, length, bridged, trace, False, factors, lateral or 0.0)
        res.extra['end_offset_m'] = end.end_m - length
        res.extra['tip_on_axis'] = on_axis
        res.extra['end_lines_m'] = [e - length for e in end.line_ends_m]
        return res

    def _lateral_at_tip(self, image: np.ndarray, curve: Centreline,
                        end_m: float | None = None) -> float | None:
        """How far the tube's axis lies beside the fitted curve at the tip [m, along the
        curve's left normal], from two cross profiles 0.6 and 1.2 diameters before it
        (before ``end_m`` along the curve if given: where a marker starts).

        The curve is fitted to the whole walk, and where the walk ran a little off the axis
        over a stretch (a white tube over a white ruler, a curl) it carries that sideways
        into the tip. The profiles there must each find a pair of edges at the tube's
        calibrated width and agree with each other; else None (the tip is not confirmed on
        the axis, and the curve's own point is kept).
        """
        d = self.cfg.manipulator_diameter_m
        prof = self.tracer.profiler
        # both profiles' centres and a point just beyond each (their direction), at once
        s = (curve.length if end_m is None else end_m) - np.array([0.6, 1.2]) * d
        p, t = curve.at(np.column_stack([s, s + 1e-4]).ravel())
        px = self.cal.plane_to_pixels(p)
        centres = []
        for a, b in ((px[0], px[1]), (px[2], px[3])):
            e = (b - a) / np.linalg.norm(b - a)
            v, k0, k1 = prof.sample(image, a[0], a[1], e[0], e[1])
            wpx = self.scale.width_px(d, a[0], a[1], e[0], e[1])
            hit = prof.find(v, k0, k1, wpx, 0.3 * wpx)
            if hit is None or hit.kind not in (PAIR, ANCHORED):
                return None
            centres.append(a + hit.offset_px * np.array([-e[1], e[0]]))
        q = self.cal.pixels_to_plane(np.array(centres))
        normal = curve.normals(t[::2])
        offsets = [float((q[i] - p[2 * i]) @ normal[i]) for i in range(2)]
        if abs(offsets[0] - offsets[1]) > self.RECENTRE_AGREE * d:
            return None
        return 0.5 * (offsets[0] + offsets[1])

    # --- the curve ----------------------------------------------------------------------
    def _fit(self, pts: np.ndarray, s_walk: np.ndarray, seen: np.ndarray, trace: Trace,
             factors: dict) -> tuple[Centreline, str]:
        """The centreline of the manipulator's length fitted to the walk's points."""
        cfg = self.cfg
        length, diameter = cfg.manipulator_length_m, cfg.manipulator_diameter_m
        heading = math.atan2(self.direction_px_plane[1], self.direction_px_plane[0])
        curve = Centreline(self.base_xz, heading, length)
        use = seen & (s_walk <= length - self.FIT_TRIM * diameter)
        if np.count_nonzero(use) < 4:
            return curve, 'too little of the tube seen to fit its centreline'
        curve.set_from_polyline(np.vstack([self.base_xz, pts[1:][s_walk[1:] <= length]]))
        weight = np.array([KIND_WEIGHT.get(int(k), 0.0) for k in trace.kinds])
        fit = curve.fit(pts[use], s_walk[use], weight[use])
        # the walk's own arc length runs ahead of the tube's where it zig-zagged (a stretch
        # placed a little off the axis and back): which points lie before the tip is
        # decided again along the fitted curve, and the curve fitted again to those
        s_curve, _ = curve.feet(pts, s_walk, window_m=0.003)
        again = seen & (s_curve <= length - self.FIT_TRIM * diameter)
        if np.count_nonzero(again) >= 4 and not np.array_equal(again, use):
            use = again
            fit = curve.fit(pts[use], s_curve[use], weight[use])
        limit = self.FIT_LIMIT * diameter
        factors['fit'] = 1.0 - fit.worst_m / limit
        kept = np.count_nonzero(fit.kept) / max(np.count_nonzero(use), 1)
        factors['fit_kept'] = float(np.clip((kept - 0.6) / 0.3, 0.0, 1.0))
        if fit.worst_m > limit:
            return curve, (f'the walk strays {1000 * fit.worst_m:.2f} mm from a smooth '
                           'centreline')
        if kept < 0.6:
            return curve, (f'only {100 * kept:.0f} % of the walk lies on a smooth centreline')
        return curve, ''

    @property
    def direction_px_plane(self) -> np.ndarray:
        """The base's axis in the plane (+z of scan_base)."""
        return np.array([0.0, 1.0])

    # --- confidence ---------------------------------------------------------------------
    def _contrast_factor(self, contrast: float) -> float:
        """0 at ``min_contrast``, 1 from three times it on."""
        m = self.cfg.min_contrast
        return float(np.clip((contrast - m) / (2.0 * m), 0.0, 1.0))

    def _image_factors(self, trace: Trace, bridged: float) -> dict:
        """Confidence factors of the walk itself (each 0-1)."""
        out = {}
        if trace.contrasts:
            out['edge_contrast'] = self._contrast_factor(percentile(trace.contrasts, 20))
        if len(trace.widths_px) >= 3:
            w = np.asarray(trace.widths_px) / np.asarray(trace.expected_px)
            spread = float(np.std(w) / max(median(w), 1e-9))
            out['width_steadiness'] = float(np.clip(1.0 - spread / 0.08, 0.0, 1.0))
        gap = self.cfg.max_gap_m
        out['seen'] = 1.0 if bridged <= 0 else float(np.clip(1.0 - bridged / max(
            gap, 1e-9), 0.0, 1.0)) if gap > 0 else 0.0
        return out

    # --- marker -------------------------------------------------------------------------
    def _with_marker(self, image: np.ndarray, trace: Trace, curve: Centreline,
                     last_seen_m: float, bridged: float, factors: dict) -> TrackResult:
        cfg = self.cfg
        length = cfg.manipulator_length_m
        expected = length + cfg.marker_offset_m
        hint = self.cal.plane_to_pixels(curve.at(expected)[0])[0]
        hit, why = self.marker.find(image, hint)
        if hit is None:
            return self._lost(why, trace, factors)
        factors['marker_area'] = float(np.clip(1.0 - abs(hit.area_ratio - 1.0) / 0.6, 0.0, 1.0))
        bead, s_m, lateral = self._marker_centre(curve, hit.centre_px, expected)
        radius = 0.5 * cfg.marker_diameter_m
        gap = max(0.0, s_m - radius - last_seen_m)
        factors['marker_gap'] = 1.0 - gap / max(cfg.max_gap_m, 1e-9) if cfg.max_gap_m > 0 \
            else (1.0 if gap == 0 else 0.0)
        if gap > cfg.max_gap_m:
            return self._lost(f'marker is {1000 * gap:.1f} mm beyond the traced backbone '
                              f'(at most max_gap_m {1000 * cfg.max_gap_m:.1f} mm is trusted)',
                              trace, factors)
        lateral_allowed = 0.5 * cfg.manipulator_diameter_m
        factors['marker_on_axis'] = 1.0 - abs(lateral) / lateral_allowed
        if abs(lateral) > lateral_allowed:
            return self._lost(f'marker is {1000 * abs(lateral):.2f} mm beside the backbone',
                              trace, factors)
        s_tip = s_m - cfg.marker_offset_m
        # the tip is taken from the marker, so its place along the curve only has to say
        # that this is the marker at the tip (the curve's length is off by a few tenths of
        # a millimetre where the walk cut a bend)
        tolerance = max(cfg.end_tolerance_m, self.MARKER_ALONG * length)
        factors['marker_position'] = 1.0 - abs(s_tip - length) / tolerance
        if abs(s_tip - length) > tolerance:
            return self._lost(f'marker places the tip at {1000 * s_tip:.2f} mm, expected '
                              f'{1000 * length:.2f} +- {1000 * tolerance:.2f} mm',
                              trace, factors)
        # a marker at the end (a bead, a flat disc) is fitted with the walk, where the walk
        # agrees: the walk's last points before it are few and read near its edge, and the
        # curve's direction there (which carries the marker's offset into the tip) was
        # found off by up to 17 deg. Not a painted dot: it lies inside the tube's outline,
        # and where it is across the tube is read from paint on a round surface, whose
        # shading leans it by up to 0.3 mm (the tube's own edges say it better)
        # (a marker within MARKER_ON_CURVE of the diameter of the curve moves it by no more
        # than that, and the tip by less: not fitted again)
        through = None if cfg.marker_shape == 'dot' or \
            abs(lateral) <= self.MARKER_ON_CURVE * cfg.manipulator_diameter_m else \
            self._through_marker(trace, curve, bead, s_m)
        if through is not None:
            curve = through
            s_m = float(curve.feet(bead[None], np.array([s_m]), window_m=0.005)[0][0])
            s_tip = s_m - cfg.marker_offset_m
        # the tip: the marker's centre moved by -marker_offset_m along the fitted curve (the
        # curve's own step from the marker to the tip, which runs along the arc behind the
        # tip and straight on past it, as the marker sits), not the curve's own point there,
        # which a walk off the axis moves
        ends = curve.at(np.array([s_m, s_tip]))[0]
        res = self._result(curve, s_tip, bridged, trace, True, factors,
                           tip_xz=bead + ends[1] - ends[0])
        res.extra['marker_area_ratio'] = hit.area_ratio
        res.extra['marker_centre_m'] = bead
        res.extra['marker_gap_m'] = gap
        res.extra['end_offset_m'] = s_tip - length
        return res

    MARKER_FIT_WEIGHT = 20.0  # the marker's centre counts as this many walk points
    MARKER_ON_CURVE = 0.02    # a marker this close to the curve [D] is not fitted with it

    def _through_marker(self, trace: Trace, curve: Centreline, centre: np.ndarray,
                        s_m: float) -> Centreline | None:
        """The walk's curve fitted again to the walk's points and the marker's centre (at
        ``s_m``), weighed as ``MARKER_FIT_WEIGHT`` walk points; None when that curve
        strays from the walk (a point the first fit kept further than ``FIT_LIMIT`` of the
        diameter from it, or fewer points kept): then the walk and the marker disagree,
        and the first curve is kept."""
        cfg = self.cfg
        d = cfg.manipulator_diameter_m
        pts = self.cal.pixels_to_plane(trace.points_px)
        pts[0] = self.base_xz
        s_walk = _arc_lengths(pts)
        s_pts, r = curve.feet(pts, s_walk, window_m=0.003)
        use = trace.measured.copy()
        use[0] = False
        use &= s_pts <= cfg.manipulator_length_m - self.FIT_TRIM * d
        use &= np.abs(r) <= self.FIT_LIMIT * d
        if np.count_nonzero(use) < 4:
            return None
        weight = np.array([KIND_WEIGHT.get(int(k), 0.0) for k in trace.kinds])[use]
        again = Centreline(curve.base, curve.heading0, curve.length, curve.knots)
        again.a = curve.a.copy()
        again._update()
        # from the walk's own fit, two steps are enough (the curve moves only near the end)
        fit = again.fit(np.vstack([pts[use], centre]), np.append(s_pts[use], s_m),
                        np.append(weight, self.MARKER_FIT_WEIGHT), iterations=2)
        walk_kept = fit.kept[:-1]
        if not fit.kept[-1] or np.count_nonzero(walk_kept) < 0.9 * len(walk_kept) or \
                float(np.max(np.abs(fit.residual_m[:-1][walk_kept]))) > self.FIT_LIMIT * d:
            return None
        return again

    def _marker_centre(self, curve: Centreline, centre_px: np.ndarray, expected_m: float
                       ) -> tuple[np.ndarray, float, float]:
        """The marker's centre on the axis in the plane, from its seen centre (pixels): its
        arc length along the curve and its distance beside it (left normal +).

        A bead's seen centre lies ``bead_shift_m`` past its centre along the axis (the tube
        hides its part behind the end face: :func:`.marker.bead_seen_part`); a painted
        dot's lies on the tube's surface, nearer the camera than the plane, and with the
        camera's pose known it is moved back onto the axis (:func:`.marker.dot_in_plane`);
        a flat marker's is its centre.
        """
        seen = self.cal.pixels_to_plane(np.asarray(centre_px, float)[None])[0]
        s_m, _ = curve.feet(seen[None], np.array([expected_m]), window_m=0.01)
        centre = seen
        shape = self.cfg.marker_shape
        if shape == 'bead' and self.bead_shift_m:
            centre = seen - self.bead_shift_m * curve.at(s_m)[1][0]
        elif shape == 'dot' and self.camera_pose is not None:
            centre = dot_in_plane(seen, curve.at(s_m)[1][0], self.camera_pose[:3, 3],
                                  self.camera_pose[:3, 2], 0.5 * self.cfg.manipulator_diameter_m)
        s_m, lateral = curve.feet(centre[None], s_m, window_m=0.01)
        return centre, float(s_m[0]), float(lateral[0])

    def _result(self, curve: Centreline, s_tip: float, bridged: float, trace: Trace,
                marker: bool, factors: dict, lateral_m: float = 0.0,
                tip_xz: np.ndarray | None = None) -> TrackResult:
        """The checked result; the tip is ``tip_xz`` if given, else the curve's point at
        ``s_tip`` moved ``lateral_m`` along its left normal."""
        confidence = float(max(0.0, min(factors.values()))) if factors else 1.0
        if confidence < self.cfg.min_confidence:
            weakest = min(factors, key=factors.get)
            return self._lost(f'confidence {confidence:.2f} below min_confidence '
                              f'{self.cfg.min_confidence:.2f} ({weakest})', trace, factors)
        if tip_xz is None:
            p, t = curve.at(s_tip)
            tip_xz = p[0] + lateral_m * curve.normals(t)[0]
        tip = np.array([tip_xz[0], 0.0, tip_xz[1]])
        backbone = None
        if bridged <= self.cfg.max_gap_m:
            xz = curve.polyline(self.cfg.backbone_points, s_tip)
            backbone = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
        tip_px = self.cal.plane_to_pixels(tip_xz[None])[0]
        return TrackResult(True, TRACKING, tip_m=tip, backbone_m=backbone, length_m=s_tip,
                           bridged_m=bridged, used_marker=marker, tip_px=tip_px,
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

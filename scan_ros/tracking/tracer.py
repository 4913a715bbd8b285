"""Follow the manipulator's silhouette from its base along its length, in pixels.

Instead of segmenting the whole image, the tracer walks along the tube: from the known base
point and direction it predicts the next centreline point one step ahead (keeping the
current curvature), reads a cross profile there and finds the tube in it
(:mod:`.profiles`: two edges the tube's known width apart, or one edge and that width), and
moves to its centre. Only a few thousand pixels are read per frame, so the cost does not
grow with resolution, and the walk keeps going round bends of any angle.

The width the tube must have at each step comes from the calibration (the manipulator's
diameter seen at that place in that direction, :class:`~.calibration.PixelScale`), not from
what the walk measured so far: a tube whose shaded side merges into the background is not
taken for a narrower one. A profile is taken only if it continues the tube (its width,
its centre near the prediction, its inside the tube's colour so far, the walk turning no
faster than the manipulator bends); where nothing is, the walk coasts along the predicted
arc for up to ``max_gap_px`` and picks the tube up again behind an occluder. Profiles may be
cut by the image border as long as the tube's edges are inside.

The walk does not look for the tip: it runs until the tube ends (or ``max_length_px``) and
the tracker fits one smooth curve of the manipulator's length to what it saw
(:mod:`.centreline`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from scan_ros.tracking.profiles import NONE, PAIR, CrossProfiler, TubeLook


@dataclass
class TraceParams:
    """Pixel-space settings, derived from the metric configuration and the calibration."""

    step_px: float
    diameter_px: float
    max_gap_px: float
    max_length_px: float
    end_zone_px: float = np.inf           # past this walked length a lost tube is its end
    min_contrast: float = 20.0
    polarity: str = 'auto'                # tube darker ('dark'), brighter, or either
    exclusion_px: np.ndarray | None = None  # polygon (k, 2) the walk must not enter (base)
    max_curvature_px: float = 0.05        # sharpest bend of the centreline [rad/px]
    # the tube's width [px] at pixel (x, y) along image direction (dx, dy)
    width_px: Callable[[float, float, float, float], float] | None = None


@dataclass
class Trace:
    """Result of one walk, in (distorted) image pixels."""

    points_px: np.ndarray                 # (k, 2) centreline from the base point on
    measured: np.ndarray                  # (k,) True where the tube was seen (False: bridged)
    kinds: np.ndarray                     # (k,) ProfileHit kind of each seen point (-1: not)
    stop: str = ''                        # why the walk stopped
    widths_px: list[float] = field(default_factory=list)    # pairs: edge distance found
    expected_px: list[float] = field(default_factory=list)  # ... and the known width there
    contrasts: list[float] = field(default_factory=list)    # edge contrast per profile
    look: TubeLook | None = None          # the tube's colours at the end of the walk
    painted: int = 0                      # profiles taken as the tube with paint on it

    @property
    def single_edge(self) -> int:
        return int(np.count_nonzero((self.kinds >= 0) & (self.kinds < PAIR)))


class Tracer:
    """Walks the tube in an image. Reusable across frames (holds no per-frame state)."""

    LOOK_RATE = 0.3               # weight of a new profile's colours in the running look
    REACH = 0.3                   # how far from the prediction the centre may be [D]
    REACH_GAP = 0.15              # ... and further per diameter coasted
    HISTORY = 6                   # points the walk's direction and curvature are fitted to

    def __init__(self, params: TraceParams) -> None:
        self.p = params
        self.profiler = CrossProfiler(params.diameter_px, params.min_contrast,
                                      params.polarity)

    def trace(self, image: np.ndarray, start_px: np.ndarray, direction: np.ndarray) -> Trace:
        """Walk from ``start_px`` (the base point) along ``direction`` until the tube ends."""
        p = self.p
        prof = self.profiler
        h, w = image.shape[:2]
        base = BaseRegion(p.exclusion_px, start_px)
        step_px, dpx = p.step_px, p.diameter_px
        max_turn = p.max_curvature_px * step_px
        width_at = p.width_px
        px, py = float(start_px[0]), float(start_px[1])
        norm = math.hypot(float(direction[0]), float(direction[1]))
        dx, dy = float(direction[0]) / norm, float(direction[1]) / norm
        pts, measured, kinds = [(px, py)], [True], [PAIR]
        widths, expected, contrasts = [], [], []
        look: TubeLook | None = None
        painted = 0
        turn, gap, length, last_good = 0.0, 0.0, 0.0, 0
        recent = [(px, py)]
        stop = 'gap'
        margin = 1.0
        while True:
            if length > p.max_length_px:
                stop = 'too long'
                break
            ex, ey, cx, cy = ahead(px, py, dx, dy, turn, step_px)
            if not (margin <= cx <= w - 1 - margin and margin <= cy <= h - 1 - margin):
                # coasting past the end near the border is a normal end of the walk
                stop = 'left image' if gap == 0 else 'gap'
                break
            hit = None
            if not base.blocks(cx, cy):
                v, k0, k1 = prof.sample(image, cx, cy, ex, ey)
                wpx = width_at(cx, cy, ex, ey) if width_at is not None else dpx
                reach = (self.REACH + self.REACH_GAP * gap / dpx) * dpx
                hit = prof.find(v, k0, k1, wpx, reach, look)
            if hit is not None:
                off = hit.offset_px
                mx, my = cx - off * ey, cy + off * ex
                ox, oy = pts[-1]
                length += math.hypot(mx - ox, my - oy)
                pts.append((mx, my))
                measured.append(True)
                kinds.append(hit.kind)
                recent.append((mx, my))
                if len(recent) > self.HISTORY:
                    recent.pop(0)
                fitted = _local_arc(recent, ex, ey) if len(recent) >= 4 else None
                if fitted is not None:
                    # the walk goes on from the arc through the last few points (one
                    # profile's noise would swing its direction by several degrees)
                    px, py, dx, dy, kappa = fitted
                    turn = max(-max_turn, min(max_turn, kappa * step_px))
                else:
                    px, py = mx, my
                    sx, sy = mx - ox, my - oy
                    sn = math.hypot(sx, sy)
                    if sn > 0 and gap == 0:
                        dx, dy = sx / sn, sy / sn
                    else:
                        dx, dy = ex, ey
                gap = 0.0
                if hit.kind == PAIR:
                    widths.append(hit.width_px)
                    expected.append(wpx)
                contrasts.append(hit.contrast)
                if look is None:
                    look = TubeLook(list(hit.inside), list(hit.left), list(hit.right))
                else:
                    look.blend(hit, self.LOOK_RATE)
                painted += int(hit.painted)
                last_good = len(pts) - 1
            else:
                gap += step_px
                length += step_px
                px, py, dx, dy = cx, cy, ex, ey
                pts.append((px, py))
                measured.append(False)
                kinds.append(NONE)
                if gap > step_px:
                    recent = recent[-1:]
                if gap > p.max_gap_px or length - gap >= p.end_zone_px:
                    # near the tip a lost tube is its end (the tracker checks it)
                    break
        return Trace(np.array(pts[:last_good + 1]), np.array(measured[:last_good + 1]),
                     np.array(kinds[:last_good + 1]), stop=stop, widths_px=widths,
                     expected_px=expected, contrasts=contrasts, look=look, painted=painted)


class BaseRegion:
    """The base block's region (a pixel polygon) the walk must not enter; tested only near
    the base point, where it can matter (a polygon test per step costs)."""

    def __init__(self, polygon: np.ndarray | None, start_px: np.ndarray) -> None:
        self.poly = polygon
        self.x, self.y = float(start_px[0]), float(start_px[1])
        self.reach = 0.0 if polygon is None else float(
            np.max(np.hypot(polygon[..., 0] - self.x, polygon[..., 1] - self.y)))

    def blocks(self, x: float, y: float) -> bool:
        return self.poly is not None and math.hypot(x - self.x, y - self.y) <= self.reach \
            and cv2.pointPolygonTest(self.poly, (x, y), False) >= 0


def ahead(px: float, py: float, dx: float, dy: float, turn: float, step: float
          ) -> tuple[float, float, float, float]:
    """The walk's prediction one ``step`` on, turning by ``turn``: (direction, centre)."""
    ct, st = math.cos(turn), math.sin(turn)
    ex, ey = ct * dx - st * dy, st * dx + ct * dy
    return ex, ey, px + step * ex, py + step * ey


def _local_arc(points: list, dx: float, dy: float) -> tuple[float, float, float, float,
                                                             float] | None:
    """Position, unit direction and curvature at the last of ``points`` from a parabola
    fitted through them (lateral offset against distance along (dx, dy)), or None."""
    x0, y0 = points[-1]
    sx = sx2 = sx3 = sx4 = sy = sxy = sx2y = 0.0
    n = len(points)
    for x, y in points:
        u = (x - x0) * dx + (y - y0) * dy
        v = -(x - x0) * dy + (y - y0) * dx
        u2 = u * u
        sx += u
        sx2 += u2
        sx3 += u2 * u
        sx4 += u2 * u2
        sy += v
        sxy += u * v
        sx2y += u2 * v
    # normal equations of v = a + b u + c u^2 (Cramer)
    # (the 3x3 determinants written out: this runs once per profile)
    det = n * (sx2 * sx4 - sx3 * sx3) - sx * (sx * sx4 - sx3 * sx2) + \
        sx2 * (sx * sx3 - sx2 * sx2)
    if abs(det) < 1e-9:
        return None
    a = (sy * (sx2 * sx4 - sx3 * sx3) - sx * (sxy * sx4 - sx3 * sx2y)
         + sx2 * (sxy * sx3 - sx2 * sx2y)) / det
    b = (n * (sxy * sx4 - sx3 * sx2y) - sy * (sx * sx4 - sx3 * sx2)
         + sx2 * (sx * sx2y - sxy * sx2)) / det
    c = (n * (sx2 * sx2y - sxy * sx3) - sx * (sx * sx2y - sxy * sx2)
         + sy * (sx * sx3 - sx2 * sx2)) / det
    norm = math.hypot(1.0, b)
    tx, ty = (dx - b * dy) / norm, (dy + b * dx) / norm
    kappa = 2.0 * c / norm ** 3
    return x0 - a * dy, y0 + a * dx, tx, ty, kappa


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


@dataclass
class _Station:
    """One profile of a chunk: where it was read and the tube's possible places in it."""

    x: float
    y: float
    ux: float                     # unit direction of the walk there
    uy: float
    width: float                  # the tube's width there [px]
    places: list                  # [(image x, image y, ProfileHit)]
    blocked: bool = False         # in the base region: nothing is taken there


class Tracer:
    """Walks the tube in an image. Reusable across frames (holds no per-frame state).

    The walk goes a chunk of ``CHUNK`` steps at a time along the arc through its last
    points: each step's profile gives the tube's possible places (:meth:`CrossProfiler.
    candidates`: pairs, a shaded pair's two readings, single edges), and the places of the
    whole chunk are chosen together (dynamic programming): the most evidence for the least
    departure from the predicted arc and between neighbours, a step left empty where
    nothing fits (a hidden stretch). One clear wrong edge cannot turn the walk: a cable
    crossing the tube, a ruler's edge or the other reading of a shaded pair has to be
    followed for several steps against the arc to win. The first ``KEEP`` steps are taken;
    the rest are weighed again with the next chunk.
    """

    LOOK_RATE = 0.3               # weight of a new profile's colours in the running look
    REACH = 0.3                   # how far from the prediction a place may be [D]
    REACH_GAP = 0.15              # ... and further per diameter coasted
    HISTORY = 6                   # points the walk's direction and curvature are fitted to
    CHUNK = 6                     # steps weighed together
    KEEP = 4                      # ... of which the first are taken
    STAY = 8.0                    # cost of a place's offset from the arc [per D^2]
    MOVE = 20.0                   # cost of the change of offset between steps [per D^2]
    EMPTY = 0.5                   # cost of a step left empty

    def __init__(self, params: TraceParams) -> None:
        self.p = params
        self.profiler = CrossProfiler(params.diameter_px, params.min_contrast,
                                      params.polarity)

    def _station(self, image: np.ndarray, x: float, y: float, ux: float, uy: float,
                 reach: float, look: TubeLook | None) -> _Station:
        p = self.p
        wpx = p.width_px(x, y, ux, uy) if p.width_px is not None else p.diameter_px
        st = _Station(x, y, ux, uy, wpx, [])
        poly = p.exclusion_px
        if poly is not None and math.hypot(x - self._base[0], y - self._base[1]) <= \
                self._poly_reach and cv2.pointPolygonTest(poly, (x, y), False) >= 0:
            st.blocked = True
            return st
        v, k0, k1 = self.profiler.sample(image, x, y, ux, uy)
        for c in self.profiler.candidates(v, k0, k1, wpx, reach, look):
            st.places.append((x - c.offset_px * uy, y + c.offset_px * ux, c))
        return st

    def _choose(self, stations: list[_Station]) -> list:
        """The best place (or None) for each station (see the class docs)."""
        inv_d2 = 1.0 / (self.p.diameter_px ** 2)
        # options per station: (offset from the station's centre, score) ; None = empty
        layers = []
        for st in stations:
            opts = [(None, -self.EMPTY, None)]
            for mx, my, c in st.places:
                off = (mx - st.x) * -st.uy + (my - st.y) * st.ux
                opts.append((off, c.score - self.STAY * off * off * inv_d2, (mx, my, c)))
            layers.append(opts)
        # value and back pointers; the offset before the chunk is 0 (on the arc)
        value = [0.0]
        offsets = [0.0]
        back = []
        for opts in layers:
            nv, no, nb = [], [], []
            for off, gain, _ in opts:
                best, arg = -math.inf, 0
                for k, (pv, po) in enumerate(zip(value, offsets)):
                    if off is None:
                        cost = pv + gain
                    else:
                        move = off - (po if po is not None else 0.0)
                        weight = self.MOVE if po is not None else 0.5 * self.MOVE
                        cost = pv + gain - weight * move * move * inv_d2
                    if cost > best:
                        best, arg = cost, k
                nv.append(best)
                no.append(off)
                nb.append(arg)
            value, offsets = nv, no
            back.append(nb)
        k = int(np.argmax(value))
        chosen = []
        for layer, nb in zip(reversed(layers), reversed(back)):
            chosen.append(layer[k][2])
            k = nb[k]
        return chosen[::-1]

    def trace(self, image: np.ndarray, start_px: np.ndarray, direction: np.ndarray) -> Trace:
        """Walk from ``start_px`` (the base point) along ``direction`` until the tube ends."""
        p = self.p
        h, w = image.shape[:2]
        poly = p.exclusion_px
        self._base = (float(start_px[0]), float(start_px[1]))
        # the base region can only matter this close to the base point
        self._poly_reach = 0.0 if poly is None else float(
            np.max(np.hypot(poly[..., 0] - self._base[0], poly[..., 1] - self._base[1])))
        step_px, dpx = p.step_px, p.diameter_px
        px, py = self._base
        norm = math.hypot(float(direction[0]), float(direction[1]))
        dx, dy = float(direction[0]) / norm, float(direction[1]) / norm
        kappa = 0.0
        pts, measured, kinds = [(px, py)], [True], [PAIR]
        widths, expected, contrasts = [], [], []
        look: TubeLook | None = None
        painted = 0
        gap, length, last_good = 0.0, 0.0, 0
        recent = [(px, py)]
        stop = ''
        margin = 1.0
        carry: list[_Station] = []
        while not stop:
            # the next steps along the arc the walk is on
            stations = []
            chunk = self.CHUNK if len(recent) >= 4 else 3
            for j in range(1, chunk + 1):
                t = step_px * j
                a = kappa * t
                if abs(a) > 1e-9:
                    along, side = math.sin(a) / kappa, (1.0 - math.cos(a)) / kappa
                else:
                    along, side = t, 0.0
                x, y = px + along * dx - side * dy, py + along * dy + side * dx
                if not (margin <= x <= w - 1 - margin and margin <= y <= h - 1 - margin):
                    break
                ux, uy = math.cos(a) * dx - math.sin(a) * dy, math.sin(a) * dx + \
                    math.cos(a) * dy
                reach = (self.REACH + self.REACH_GAP * (gap + (t if gap > 0 else 0.0)) / dpx) \
                    * dpx
                old = carry[j - 1] if j <= len(carry) else None
                if old is not None and math.hypot(old.x - x, old.y - y) < 0.2 * dpx:
                    # read with the last chunk: its places stay where they are in the image
                    old.x, old.y, old.ux, old.uy = x, y, ux, uy
                    stations.append(old)
                else:
                    stations.append(self._station(image, x, y, ux, uy, reach, look))
            if not stations:
                stop = 'left image' if gap == 0 else 'gap'
                break
            chosen = self._choose(stations)
            keep = (self.KEEP if chunk == self.CHUNK else 2) if len(stations) == chunk else \
                len(stations)
            for st, place in zip(stations[:keep], chosen[:keep]):
                if length > p.max_length_px:
                    stop = 'too long'
                    break
                if place is not None and not st.blocked:
                    mx, my, c = place
                    ox, oy = pts[-1]
                    length += math.hypot(mx - ox, my - oy)
                    pts.append((mx, my))
                    measured.append(True)
                    kinds.append(c.kind)
                    recent.append((mx, my))
                    if len(recent) > self.HISTORY:
                        recent.pop(0)
                    if c.kind == PAIR:
                        widths.append(c.width_px)
                        expected.append(st.width)
                    contrasts.append(c.contrast)
                    if look is None:
                        look = TubeLook(list(c.inside), list(c.left), list(c.right))
                    else:
                        look.blend(c, self.LOOK_RATE)
                    painted += int(c.painted)
                    last_good = len(pts) - 1
                    gap = 0.0
                    px, py, dx, dy = mx, my, st.ux, st.uy
                else:
                    gap += step_px
                    length += step_px
                    pts.append((st.x, st.y))
                    measured.append(False)
                    kinds.append(NONE)
                    if gap > step_px:
                        recent = recent[-1:]
                    px, py, dx, dy = st.x, st.y, st.ux, st.uy
                    if gap > p.max_gap_px or length - gap >= p.end_zone_px:
                        # near the tip a lost tube is its end (the tracker checks it)
                        stop = 'gap'
                        break
            if stop:
                break
            if len(stations) < chunk:
                stop = 'left image' if gap == 0 else 'gap'
                break
            carry = stations[keep:]
            if gap == 0 and len(recent) >= 4:
                fitted = _local_arc(recent, dx, dy)
                if fitted is not None:
                    # the walk goes on from the arc through the last few points (one
                    # profile's noise would swing its direction by several degrees)
                    px, py, dx, dy, kappa = fitted
                    kappa = max(-p.max_curvature_px, min(p.max_curvature_px, kappa))
            elif gap == 0 and len(recent) >= 2:
                (ax, ay), (bx, by) = recent[-2], recent[-1]
                nn = math.hypot(bx - ax, by - ay)
                if nn > 0:
                    dx, dy = (bx - ax) / nn, (by - ay) / nn
        return Trace(np.array(pts[:last_good + 1]), np.array(measured[:last_good + 1]),
                     np.array(kinds[:last_good + 1]), stop=stop, widths_px=widths,
                     expected_px=expected, contrasts=contrasts, look=look, painted=painted)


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
    m = ((n, sx, sx2), (sx, sx2, sx3), (sx2, sx3, sx4))
    det = _det3(m)
    if abs(det) < 1e-9:
        return None
    a = _det3(((sy, sx, sx2), (sxy, sx2, sx3), (sx2y, sx3, sx4))) / det
    b = _det3(((n, sy, sx2), (sx, sxy, sx3), (sx2, sx2y, sx4))) / det
    c = _det3(((n, sx, sy), (sx, sx2, sxy), (sx2, sx3, sx2y))) / det
    norm = math.hypot(1.0, b)
    tx, ty = (dx - b * dy) / norm, (dy + b * dx) / norm
    kappa = 2.0 * c / norm ** 3
    return x0 - a * dy, y0 + a * dx, tx, ty, kappa


def _det3(m: tuple) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)

"""A walk that follows the tube by searching whole arcs, segment by segment.

The profile walks (:mod:`.tracer`, :mod:`.seen_width_walk`) decide one cross profile at a
time, so a few early profiles placed off the axis (a shaded rim that merges into the
background, a highlight taken for an edge, a cable crossing the tube) bend their
prediction away from the tube and they lose it after a few millimetres. This walk decides
over a longer stretch. From the base point and the base's axis it tries every arc of one
segment (1.5 diameters) over a grid of curvatures and, after the first segment, small
changes of direction, and keeps the arc along which the image looks most like the tube: at
each of its points the band of the tube's calibrated width differs from the bands just
beyond both of its edges (the smaller of the two colour distances; no polarity is
assumed). A kink between segments costs a little, so flat evidence does not let the arcs
zig-zag along one rim. After the first segments the tube's colour is known, and a stretch
unlike it (a shadow, a cable of another colour) scores less. A crossing object spoils a few
points of an arc, not the choice of the arc.

The chosen arc is then moved across onto the tube: per point, the offset (within about a
fifth of the width) at which either the band (``centre='band'``) or the steps at both of
the tube's expected edges (``centre='edges'``: a shaded rim that is weak still counts where
it is sharp) look most like the tube, and a straight line through those offsets over the
segment. The next segment starts at the moved arc's end, along its direction. A point is
seen where the tube's evidence there reaches ``min_contrast``; where no arc finds the tube
the walk coasts along the last curvature for up to ``max_gap_px``.

The result is the same :class:`~.tracer.Trace` as the profile walks', fitted and checked
by the tracker the same way; the tracker tries this walk only where the profile walks
fail, and asks more of its result (:meth:`~.tracker.BackboneTracker.measure`). Nothing here
imports rclpy.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from scan_ros.tracking.profiles import BAND, NONE, PAIR
from scan_ros.tracking.tracer import Trace, TraceParams

CENTRES = ('edges', 'band')


class ArcSearchTracer:
    """Walks the tube by whole arcs. Reusable across frames (holds no per-frame state)."""

    SEGMENT = 1.5                  # segment length [D]
    POINTS = 10                    # arc points per segment scored
    LATERAL = 31                   # samples across the arc, over +-1.1 of the width
    SHIFT = 3                      # recentring tried up to this many samples either side
    TURN_DEG = 6.0                 # largest change of direction between segments [deg]
    TURNS = 7                      # ... in this many steps
    TURN_COST = 0.2                # a kink of TURN_DEG costs this share of the contrast
    CURVATURE_STEP = 0.6           # curvature grid step [px of the arc end's offset]
    CURVATURE_CHANGE = 0.45        # curvature searched around the last one [max curvature]
    LOOK_RATE = 0.3                # weight of a new segment in the tube's colour
    UNLIKE = 0.35                  # colour further from the tube's than this share of its
                                   # contrast lowers the evidence
    SEEN_LEAST = 0.3               # share of a segment's points that must see the tube
    REGAIN = 0.5                   # after a gap, arcs start up to this far across [D]

    def __init__(self, params: TraceParams, centre: str = 'edges') -> None:
        if centre not in CENTRES:
            raise ValueError(f'centre must be one of {", ".join(CENTRES)}')
        self.p = params
        self.centre = centre
        self.seg_px = self.SEGMENT * params.diameter_px
        self.u = np.linspace(-1.1, 1.1, self.LATERAL)          # across, shares of the width
        self.du = float(self.u[1] - self.u[0])
        # the bands across (slices of the samples: views, no copies)
        self.inner = _span(self.u, -0.45, 0.45)
        self.left = _span(self.u, -0.9, -0.55)
        self.right = _span(self.u, 0.55, 0.9)
        self.u32 = self.u.astype(np.float32)
        # curvature grid: the arc's end moves by CURVATURE_STEP px between neighbours
        kmax = params.max_curvature_px
        dk = 2.0 * self.CURVATURE_STEP / self.seg_px ** 2
        n = int(math.ceil(kmax / dk))
        self.kappas = np.arange(-n, n + 1) * dk
        self.turns = np.radians(np.linspace(-self.TURN_DEG, self.TURN_DEG, self.TURNS))
        self.shifts = np.linspace(-self.REGAIN, self.REGAIN, 2 * round(self.REGAIN / 0.1) + 1)

    # --- one segment ------------------------------------------------------------------
    def _arcs(self, x: float | np.ndarray, y: float | np.ndarray, phi: np.ndarray,
              kappa: np.ndarray, seg: float) -> tuple[np.ndarray, np.ndarray]:
        """Points (c, m, 2) and direction angles (c, m) of the arcs from (x, y) (one point
        or (c,) points) with start angles ``phi`` (c,) and curvatures ``kappa`` (c,)
        [rad/px], ``seg`` long."""
        s = np.linspace(seg / self.POINTS, seg, self.POINTS)[None, :]
        half = 0.5 * kappa[:, None] * s
        chord = s * np.sinc(half / np.pi)                   # chord length of each arc
        mid = phi[:, None] + half
        x0, y0 = np.reshape(x, (-1, 1)), np.reshape(y, (-1, 1))
        pts = np.stack([x0 + chord * np.cos(mid), y0 + chord * np.sin(mid)], axis=-1)
        return pts, phi[:, None] + 2.0 * half

    def _samples(self, image: np.ndarray, pts: np.ndarray, ang: np.ndarray, w: float
                 ) -> np.ndarray:
        """Colours (c, m, LATERAL, C) across the arcs' points, ``w`` px being the width."""
        off = self.u32 * np.float32(w)
        c, m = ang.shape
        mx = pts[..., 0].astype(np.float32).reshape(c * m, 1) - \
            np.sin(ang, dtype=np.float32).reshape(c * m, 1) * off
        my = pts[..., 1].astype(np.float32).reshape(c * m, 1) + \
            np.cos(ang, dtype=np.float32).reshape(c * m, 1) * off
        vals = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return vals.reshape(c, m, len(off), -1).astype(np.float32)

    def _evidence(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per point: the tube's evidence (the smaller colour distance of the middle band
        to the bands beyond either edge) and the middle band's colour."""
        def mean(span: slice) -> np.ndarray:
            return vals[:, :, span].sum(axis=2) * (1.0 / (span.stop - span.start))

        inside = mean(self.inner)
        dl = np.einsum('cmk,cmk->cm', *(2 * (inside - mean(self.left),)))
        dr = np.einsum('cmk,cmk->cm', *(2 * (inside - mean(self.right),)))
        return np.sqrt(np.minimum(dl, dr) * (1.0 / vals.shape[-1])), inside

    def _offsets(self, vals: np.ndarray) -> np.ndarray:
        """Per point of one arc (m, k, C samples across): the offset [shares of the width]
        within SHIFT samples at which it looks most like the tube (see the module docs)."""
        m, k, ch = vals.shape
        cs = np.concatenate([np.zeros((m, 1, ch), np.float32), np.cumsum(vals, axis=1)],
                            axis=1)

        def band(lo: float, hi: float, shift: int) -> np.ndarray:
            a = max(0, int(np.searchsorted(self.u, lo - 1e-9)) + shift)
            b = min(k, int(np.searchsorted(self.u, hi + 1e-9)) + shift)
            return (cs[:, b] - cs[:, a]) / max(b - a, 1)

        def dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.sqrt(np.mean((a - b) ** 2, axis=-1))

        shifts = range(-self.SHIFT, self.SHIFT + 1)
        score = np.empty((m, len(shifts)), np.float32)
        for j, sh in enumerate(shifts):
            if self.centre == 'edges':
                score[:, j] = dist(band(-0.5, -0.38, sh), band(-0.62, -0.5, sh)) + \
                    dist(band(0.38, 0.5, sh), band(0.5, 0.62, sh))
            else:
                inside = band(-0.45, 0.45, sh)
                score[:, j] = np.minimum(dist(inside, band(-0.9, -0.55, sh)),
                                         dist(inside, band(0.55, 0.9, sh)))
        j = np.argmax(score, axis=1)
        off = j.astype(np.float64)
        inner = (j > 0) & (j < len(shifts) - 1)
        r = np.arange(m)[inner]
        a, b, c = score[r, j[inner] - 1], score[r, j[inner]], score[r, j[inner] + 1]
        den = a - 2.0 * b + c
        off[inner] += np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
        return (off - self.SHIFT) * self.du

    def _score(self, image: np.ndarray, x: float, y: float, phi0: float, across: np.ndarray,
               turn: np.ndarray, kappa: np.ndarray, seg: float, wpx: float,
               look: np.ndarray | None, look_contrast: float, check_base: bool) -> tuple:
        """The arcs starting ``across`` [px] beside (x, y), turned by ``turn`` from
        ``phi0``, of curvature ``kappa`` (all (c,)): their totals (mean evidence less the
        kink's cost), the per-point evidence, middle colour, score and in-image flags, the
        arcs' points and angles and the samples across them."""
        h, w_img = image.shape[:2]
        phi = phi0 + turn
        arc, ang = self._arcs(x - across * math.sin(phi0), y + across * math.cos(phi0),
                              phi, kappa, seg)
        vals = self._samples(image, arc, ang, wpx)
        ev, inside = self._evidence(vals)
        score = ev.copy()
        if look is not None:
            # a stretch unlike the tube's colour is not the tube (a shadow, a cable)
            unlike = np.sqrt(np.mean((inside - look) ** 2, axis=-1))
            score -= np.maximum(0.0, unlike - self.UNLIKE * look_contrast)
        inb = (arc[..., 0] >= 1) & (arc[..., 0] <= w_img - 2) & (arc[..., 1] >= 1) & \
            (arc[..., 1] <= h - 2)
        score = np.where(inb, score, 0.0)
        if check_base:
            score = np.where(_inside_convex(self.p.exclusion_px.reshape(-1, 2), arc), -1e3,
                             score)
        kink = self.TURN_COST * max(look_contrast, self.p.min_contrast) * np.abs(turn) / \
            max(math.radians(self.TURN_DEG), 1e-9)
        return score.mean(axis=1) - kink, ev, inside, score, inb, arc, ang, vals

    def _search(self, image: np.ndarray, x: float, y: float, phi0: float, axes: tuple,
                seg: float, wpx: float, look: np.ndarray | None, look_contrast: float,
                check_base: bool) -> tuple:
        """:meth:`_score` of the arcs near the best one on the grid ``axes`` (starts
        across [px], turns, curvatures), and their curvatures: coarse to fine, every third
        curvature and turn and every second start across first, then the neighbours of the
        best of those."""
        def scored(index: tuple) -> tuple:
            across, turn, kap = (a[i] for a, i in zip(axes, index, strict=True))
            return self._score(image, x, y, phi0, across, turn, kap, seg, wpx, look,
                               look_contrast, check_base) + (kap,)

        coarse = _grid(*(_every(len(a), n) for a, n in zip(axes, (2, 3, 3), strict=True)))
        total = scored(coarse)[0]
        top = [int(i[int(np.argmax(total))]) for i in coarse]
        return scored(_grid(*(np.arange(max(0, t - r), min(len(a), t + r + 1))
                              for a, t, r in zip(axes, top, (1, 2, 2), strict=True))))

    # --- the walk ---------------------------------------------------------------------
    def trace(self, image: np.ndarray, start_px: np.ndarray, direction: np.ndarray) -> Trace:
        """Walk from ``start_px`` (the base point) along ``direction`` until the tube ends."""
        p = self.p
        h, w_img = image.shape[:2]
        x, y = float(start_px[0]), float(start_px[1])
        phi0 = math.atan2(float(direction[1]), float(direction[0]))
        kappa = 0.0
        pts, measured, kinds, contrasts = [(x, y)], [True], [PAIR], []
        length, gap, last_good = 0.0, 0.0, 0
        look: np.ndarray | None = None          # the tube's colour so far
        look_contrast = 0.0
        stop = 'too long'
        ramp = np.linspace(1.0 / self.POINTS, 1.0, self.POINTS)
        near_base = None if p.exclusion_px is None else float(np.max(np.hypot(
            p.exclusion_px[..., 0] - x, p.exclusion_px[..., 1] - y)))
        while length < p.max_length_px:
            seg = min(self.seg_px, p.max_length_px - length + p.step_px)
            if look is None and length == 0.0:
                # the tube leaves the base along its axis: no turn, any curvature
                ks, turns = self.kappas, np.zeros(1)
            else:
                ks = self.kappas[np.abs(self.kappas - kappa) <=
                                 self.CURVATURE_CHANGE * p.max_curvature_px]
                turns = self.turns
            # after a stretch coasted over, the tube may be beside the coasted arc: the
            # next arcs start from points across it too
            shifts = self.shifts if gap > 0 else np.zeros(1)
            wpx = p.width_px(x, y, math.cos(phi0), math.sin(phi0)) if p.width_px \
                else p.diameter_px
            check_base = near_base is not None and math.hypot(
                x - start_px[0], y - start_px[1]) <= near_base + seg + self.REGAIN * \
                p.diameter_px
            axes = (shifts * p.diameter_px, turns, ks)

            total, ev, inside, score, inb, arc, ang, vals, kap = self._search(
                image, x, y, phi0, axes, seg, wpx, look, look_contrast, check_base)
            best = int(np.argmax(total))
            seen = (ev[best] >= p.min_contrast) & inb[best] & (score[best] >= 0.5 * ev[best])
            if np.count_nonzero(seen) < self.SEEN_LEAST * self.POINTS:
                # no arc finds the tube here: coast on along the last curvature
                arc_pts, arc_ang = self._arcs(x, y, np.array([phi0]), np.array([kappa]), seg)
                arc_pts, arc_ang = arc_pts[0], arc_ang[0]
                seen[:] = False
            else:
                arc_pts, arc_ang = arc[best].copy(), ang[best].copy()
                kappa = float(kap[best])
                off = self._offsets(vals[best]) * wpx
                if np.count_nonzero(seen) >= 3:
                    slope, at0 = np.polyfit(ramp[seen], off[seen], 1)
                    line = at0 + slope * ramp
                    arc_pts[:, 0] -= line * np.sin(arc_ang)
                    arc_pts[:, 1] += line * np.cos(arc_ang)
                    arc_ang += math.atan2(slope, seg)
                colour = inside[best][seen].mean(axis=0)
                contrast = float(np.median(ev[best][seen]))
                if look is None:
                    look, look_contrast = colour, contrast
                else:
                    look = (1 - self.LOOK_RATE) * look + self.LOOK_RATE * colour
                    look_contrast += self.LOOK_RATE * (contrast - look_contrast)
            for i in range(self.POINTS):
                ax, ay = float(arc_pts[i, 0]), float(arc_pts[i, 1])
                step = math.hypot(ax - pts[-1][0], ay - pts[-1][1])
                length += step
                pts.append((ax, ay))
                measured.append(bool(seen[i]))
                kinds.append(BAND if seen[i] else NONE)
                if seen[i]:
                    gap = 0.0
                    contrasts.append(float(ev[best][i]))
                    last_good = len(pts) - 1
                else:
                    gap += step
                    if gap > p.max_gap_px:
                        break
            if gap > p.max_gap_px:
                stop = 'gap'
                break
            if not inb[best].all() and seen.any():
                stop = 'left image' if seen[-1] else 'gap'
                break
            x, y = float(arc_pts[-1, 0]), float(arc_pts[-1, 1])
            phi0 = float(arc_ang[-1])
        return Trace(np.array(pts[:last_good + 1]), np.array(measured[:last_good + 1]),
                     np.array(kinds[:last_good + 1]), stop=stop, contrasts=contrasts)


def _every(n: int, step: int) -> np.ndarray:
    """Indices 0..n-1 every ``step`` from the middle out, with both ends."""
    mid = n // 2
    return np.unique(np.concatenate([np.arange(mid, -1, -step), np.arange(mid, n, step),
                                     [0, n - 1]]))


def _grid(*axes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every combination of the index arrays, one flat index array per axis."""
    return tuple(g.ravel() for g in np.meshgrid(*axes, indexing='ij'))


def _span(u: np.ndarray, lo: float, hi: float) -> slice:
    """The slice of the sorted samples ``u`` from ``lo`` to ``hi`` (both included)."""
    return slice(int(np.searchsorted(u, lo - 1e-9)), int(np.searchsorted(u, hi + 1e-9)))


def _inside_convex(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """True for points (..., 2) inside the convex polygon ``poly`` (k, 2)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (pts[..., None, 1] - a[:, 1]) - \
        (b[:, 1] - a[:, 1]) * (pts[..., None, 0] - a[:, 0])
    return np.all(cross >= 0, axis=-1) | np.all(cross <= 0, axis=-1)

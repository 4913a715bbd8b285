"""The whole tube at once: a curve of the manipulator's length fitted to the image.

The walks (:mod:`.tracer`, :mod:`.seen_width_walk`, :mod:`.arc_search`) decide as they go,
so a stretch where the tube's evidence is weak or misleading (see-through notches, a dark
tube on dark cloth, a light tube on light wood, a shaded side fading into the background)
ends them early although the whole tube is plainly visible. This search decides over the
whole length instead. The tube does not stretch and bends smoothly: from the base point,
along the base's axis, it runs exactly ``length_m``, and its curvature (in the bending
plane) is taken piecewise linear in arc length over ``KNOTS`` knots (the static model's
shapes, bends to +-215 deg, are followed this way within a few hundredths of a millimetre).

A candidate curve is scored by the tube's evidence along all of it, at points every
``SPACING`` diameters: the samples across each point (the calibrated width) averaged over
its neighbours along the curve (about a joint's pitch, so that notches average out), then
the geometric mean of two polarity-free measures: the arc walks' band against both flanks
(the smaller colour distance) and the mean colour step at the two expected edges (the
mean, not the smaller: a shaded edge that fades into the background must not pull the
curve to the lit side). The curve's score is the mean of its lowest ``LOWER`` share of
points (it must be on the tube all along; a crossing rod or a highlight over a few points
neither carries nor sinks it), less where its band's colour is unlike its own median (a
shadow, another object), less part of what looks like the tube just past its end (a curve
that stops short of the tube's end).

The search is coarse to fine: a beam over the knots (the curvature at the first two knots
on a grid, then each further knot on a grid around the last; each step scored one knot
ahead with the curvature held, keeping the best few curves that end in different places),
then each knot's curvature refined in turn with a shrinking step. The best curve gives
three :class:`~.tracer.Trace` (:meth:`CurveSearch.traces`), which the tracker fits, checks
and confirms like an arc walk's. Nothing here imports rclpy.
"""

from __future__ import annotations

import numpy as np

from scan_ros.tracking.arc_search import ArcSearchTracer, _inside_convex, _span
from scan_ros.tracking.calibration import PlaneCalibration
from scan_ros.tracking.centreline import Centreline
from scan_ros.tracking.profiles import BAND, NONE, CrossProfiler, TubeLook
from scan_ros.tracking.tracer import Trace


class CurveSearch:
    """Fits the whole tube's centreline to one frame (holds no per-frame state)."""

    KNOTS = 7                  # curvature knots, evenly spaced from the base to the tip
    SPACING = 0.25             # points scored along the curve, every this share of D
    GRID = 15                  # curvature values per knot on the coarse grid
    AHEAD = 1                  # knots scored ahead of the one searched
    BEAM = 8                   # curves kept between knots
    CELL = 0.3                 # ... ending at least this far apart [D]
    PAST = (0.3, 0.8)          # scored past the tip, from and to [D]
    PAST_COST = 0.5            # weight of the evidence there
    LOWER = 0.7                # the score: mean of this lower share of the points
    UNLIKE_COST = 0.5          # weight of the colour penalty
    UNLIKE = 0.5               # colour further than this share of the median evidence
                               # from the curve's median colour lowers the evidence
    REACH = 0.4                # a profile's tube centre within this share of D of the curve
    ALONG = 1                  # samples averaged over this many neighbours either side
                               # along the curve (a joint's pitch: notches average out)
    LOOK_RATE = 0.3            # weight of a new profile in the tube's running colours
    PASSES = 2                 # profile passes, each followed by a fit of the centreline
    REFINE = (0.5, 0.25, 0.12, 0.06)   # refinement steps [shares of the coarse grid step]

    def __init__(self, arcs: ArcSearchTracer, cal: PlaneCalibration, base_xz: np.ndarray,
                 heading_rad: float, length_m: float, diameter_m: float,
                 max_curvature_m: float, min_contrast: float, step_m: float,
                 profiler: CrossProfiler) -> None:
        self.arcs, self.cal, self.profiler = arcs, cal, profiler
        self.base = np.asarray(base_xz, float)
        self.heading0 = float(heading_rad)
        self.length, self.diameter = float(length_m), float(diameter_m)
        self.min_contrast, self.step = float(min_contrast), float(step_m)
        ds = self.SPACING * diameter_m
        n = int(np.ceil(length_m / ds))
        beyond = np.arange(self.PAST[0], self.PAST[1] + 1e-9, self.SPACING) * diameter_m
        # scored arc lengths: the tube, then just past its tip (the background there)
        self.s = np.concatenate([np.linspace(0.0, length_m, n + 1), length_m + beyond])
        self.tube = n + 1
        knots = np.linspace(0.0, length_m, self.KNOTS)
        # curvature at s = basis @ knot curvatures (piecewise linear)
        self.basis = np.stack([np.interp(self.s, knots, np.eye(self.KNOTS)[k])
                               for k in range(self.KNOTS)], axis=1)
        self.knot_s = knots
        self.kmax = float(max_curvature_m)
        self.kgrid = np.linspace(-self.kmax, self.kmax, self.GRID)
        self.kstep = float(self.kgrid[1] - self.kgrid[0])
        self.wpx = arcs.p.diameter_px

    # --- geometry -----------------------------------------------------------------------
    def curves(self, kappa: np.ndarray, s: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Plane points (c, m, 2) and headings (c, m) of the curves with knot curvatures
        ``kappa`` (c, KNOTS) [1/m], at the scored arc lengths (or ``s``)."""
        k = kappa @ self.basis.T                                    # (c, M)
        ds = np.diff(self.s)
        heading = self.heading0 + np.concatenate(
            [np.zeros((len(k), 1)), np.cumsum(0.5 * (k[:, 1:] + k[:, :-1]) * ds, axis=1)],
            axis=1)
        mid = 0.5 * (heading[:, 1:] + heading[:, :-1])
        steps = np.stack([np.cos(mid) * ds, np.sin(mid) * ds], axis=-1)
        pts = np.concatenate([np.zeros((len(k), 1, 2)), np.cumsum(steps, axis=1)], axis=1)
        pts += self.base
        if s is not None:
            pts = np.stack([np.stack([np.interp(s, self.s, p[:, i]) for i in range(2)], -1)
                            for p in pts])
            heading = np.stack([np.interp(s, self.s, h) for h in heading])
        return pts, heading

    def _pixels(self, pts: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel points (c, m, 2) and pixel direction angles (c, m) of plane points."""
        c, m = heading.shape
        ahead = pts + 1e-4 * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        px = self.cal.plane_to_pixels(np.concatenate([pts.reshape(-1, 2),
                                                      ahead.reshape(-1, 2)]))
        a, b = px[:c * m].reshape(c, m, 2), px[c * m:].reshape(c, m, 2)
        d = b - a
        return a, np.arctan2(d[..., 1], d[..., 0])

    # --- evidence -----------------------------------------------------------------------
    def evidence(self, image: np.ndarray, pts: np.ndarray, heading: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per point: the tube's evidence, the band's colour, whether it is in the image,
        and the samples across (see :class:`~.arc_search.ArcSearchTracer`)."""
        px, ang = self._pixels(pts, heading)
        h, w = image.shape[:2]
        vals = _along_mean(self.arcs._samples(image, px, ang, self.wpx), self.ALONG)
        band, inside = self.arcs._evidence(vals)
        ev = np.sqrt(np.maximum(band, 0.0) * self._edges(vals))
        inb = (px[..., 0] >= 1) & (px[..., 0] <= w - 2) & (px[..., 1] >= 1) & \
            (px[..., 1] <= h - 2)
        ev = np.where(inb, ev, 0.0)
        if self.arcs.p.exclusion_px is not None:
            # nothing of the tube lies inside the base block below the base point
            ev = np.where(_inside_convex(self.arcs.p.exclusion_px.reshape(-1, 2), px),
                          -1e3, ev)
        return ev, inside, inb, vals

    def _edges(self, vals: np.ndarray) -> np.ndarray:
        """Per point: the mean of the colour steps across the tube's two expected edges
        (just inside against just outside each)."""
        u = self.arcs.u

        def mean(lo: float, hi: float) -> np.ndarray:
            span = _span(u, lo, hi)
            return vals[:, :, span].mean(axis=2)

        def dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.sqrt(np.mean((a - b) ** 2, axis=-1))

        left = dist(mean(-0.45, -0.3), mean(-0.7, -0.55))
        right = dist(mean(0.3, 0.45), mean(0.55, 0.7))
        return 0.5 * (left + right)

    def score(self, image: np.ndarray, kappa: np.ndarray, upto: int | None = None
              ) -> np.ndarray:
        """How much each curve (c, KNOTS) looks like the tube, over its first ``upto``
        scored points (all by default; the whole length with what lies just past the tip):
        see the module docs."""
        pts, heading = self.curves(kappa)
        if upto is not None and upto < self.tube:
            pts, heading = pts[:, :upto], heading[:, :upto]
        ev, inside, _, _ = self.evidence(image, pts, heading)
        if ev.shape[1] <= self.tube:
            return self._total(ev, inside)
        # the whole tube: less what looks like the tube just past the tip (a curve that
        # ends short of the tube's end, or runs off its side)
        past = ev[:, self.tube:].mean(axis=1)
        return self._total(ev[:, :self.tube], inside[:, :self.tube]) - self.PAST_COST * past

    def _total(self, ev: np.ndarray, inside: np.ndarray) -> np.ndarray:
        look = np.median(inside, axis=1, keepdims=True)
        level = np.median(ev, axis=1, keepdims=True)
        unlike = np.sqrt(np.mean((inside - look) ** 2, axis=-1))
        score = ev - self.UNLIKE_COST * np.maximum(0.0, unlike - self.UNLIKE * level)
        # the lower share of the points: a curve must be on the tube all along, and a few
        # points on something brighter (a rod, a highlight) do not carry it
        keep = max(1, int(round(self.LOWER * score.shape[1])))
        return np.partition(score, keep - 1, axis=1)[:, :keep].mean(axis=1)

    # --- the search ---------------------------------------------------------------------
    def fit(self, image: np.ndarray) -> np.ndarray:
        """The knot curvatures (KNOTS,) of the curve that looks most like the tube."""
        g = self.kgrid
        k0, k1 = np.meshgrid(g, g, indexing='ij')
        cand = np.zeros((k0.size, self.KNOTS))
        cand[:, 0], cand[:, 1] = k0.ravel(), k1.ravel()
        for knot in range(1, self.KNOTS):
            if knot > 1:
                # each kept curve, the next knot on the grid around its last curvature
                prev = cand[:, knot - 1][:, None]
                nxt = np.clip(prev + (g[None, :] * 0.5), -self.kmax, self.kmax)
                cand = np.repeat(cand, len(g), axis=0)
                cand[:, knot] = nxt.ravel()
                cand[:, knot + 1:] = cand[:, [knot]]
            else:
                cand[:, 2:] = cand[:, [1]]
            # scored one knot further on, the curvature held: a knot's curvature bends the
            # curve little before it, and a wrong one leaves the tube after it
            ahead = self.knot_s[min(knot + self.AHEAD, self.KNOTS - 1)]
            upto = int(np.searchsorted(self.s, ahead, side='right'))
            total = self.score(image, cand, upto)
            cand = self._keep(cand, total, upto)
        best = cand[0]
        return self._refine(image, best)

    def _keep(self, cand: np.ndarray, total: np.ndarray, upto: int) -> np.ndarray:
        """The best BEAM curves, at most one per CELL at their ends, best first."""
        order = np.argsort(-total)
        ends = self.curves(cand[order])[0][:, upto - 1]
        cell = np.floor(ends / (self.CELL * self.diameter)).astype(int)
        _, first = np.unique(cell, axis=0, return_index=True)
        keep = order[np.sort(first)][:self.BEAM]
        return cand[keep]

    def _refine(self, image: np.ndarray, kappa: np.ndarray) -> np.ndarray:
        """Each knot's curvature moved in turn by +-step (shrinking), while that helps."""
        best = kappa.copy()
        best_score = float(self.score(image, best[None])[0])
        for share in self.REFINE:
            step = share * self.kstep
            for _ in range(3):
                moves = np.concatenate([np.eye(self.KNOTS), -np.eye(self.KNOTS)]) * step
                cand = np.clip(best[None] + moves, -self.kmax, self.kmax)
                total = self.score(image, cand)
                i = int(np.argmax(total))
                if total[i] <= best_score:
                    break
                best, best_score = cand[i], float(total[i])
        return best

    def traces(self, image: np.ndarray) -> tuple[Trace, Trace, Trace]:
        """The fitted curve as three walks' traces, to be tried in turn: its points (every
        walk step) moved across onto the tube by the arc walks' cross offsets; the tube's
        centre in cross profiles along it (the profile walks' profiler, with the tube's
        running colours) after ``PASSES`` refits of the centreline to them; the curve's
        own points. A point of the first and last is seen where its evidence reaches
        ``min_contrast``."""
        kappa = self.fit(image)
        s = np.arange(0.0, self.length + 0.5 * self.step, self.step)
        pts, heading = self.curves(kappa[None], s)
        curve = Centreline(self.base, self.heading0, self.length)
        curve.set_from_polyline(pts[0])
        for _ in range(self.PASSES):
            found, seen, _, _ = self._profiles(image, curve, s)
            use = seen.copy()
            use[0] = False
            if np.count_nonzero(use) < 4:
                break
            curve.fit(self.cal.pixels_to_plane(found[use]), s[use])
        found, seen, kinds, contrasts = self._profiles(image, curve, s)
        refined = self._trace(image, found, seen, kinds, contrasts)
        ev, _, inb, vals = self.evidence(image, pts, heading)
        px, ang = self._pixels(pts, heading)
        seen = (ev[0] >= self.min_contrast) & inb[0]
        seen[0] = True
        plain = self._trace(image, px[0], seen, np.where(seen, BAND, NONE),
                            [float(e) for e in ev[0][seen][1:]])
        off = self.arcs._offsets(vals[0]) * self.wpx
        moved = px[0] + off[:, None] * np.column_stack([-np.sin(ang[0]), np.cos(ang[0])])
        moved[0] = px[0][0]
        shifted = self._trace(image, moved, seen, np.where(seen, BAND, NONE),
                              [float(e) for e in ev[0][seen][1:]])
        return shifted, refined, plain

    def _trace(self, image: np.ndarray, px: np.ndarray, seen: np.ndarray, kinds: np.ndarray,
               contrasts: list) -> Trace:
        last = int(np.flatnonzero(seen)[-1])
        inb = self._inside(image, px)
        stop = 'left image' if not inb.all() and seen[~inb].any() else 'fitted'
        return Trace(px[:last + 1], seen[:last + 1], kinds[:last + 1], stop=stop,
                     contrasts=contrasts)

    @staticmethod
    def _inside(image: np.ndarray, px: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        return (px[:, 0] >= 1) & (px[:, 0] <= w - 2) & (px[:, 1] >= 1) & (px[:, 1] <= h - 2)

    def _profiles(self, image: np.ndarray, curve: Centreline, s: np.ndarray) -> tuple:
        """The tube's centre in a cross profile at each ``s`` along ``curve`` (pixels; the
        curve's own point where no pair of edges the tube's width apart is near it)."""
        p, t = curve.at(s)
        px = self.cal.plane_to_pixels(np.concatenate([p, p + 1e-4 * t]))
        n = len(s)
        px, d = px[:n], px[n:] - px[:n]
        d /= np.linalg.norm(d, axis=1)[:, None]
        inb = self._inside(image, px)
        out = px.copy()
        seen = np.zeros(n, bool)
        kinds = np.full(n, NONE)
        contrasts = []
        prof, width = self.profiler, self.arcs.p.width_px
        look: TubeLook | None = None      # the tube's colours so far (as the walks keep)
        for i in range(1, n):
            if not inb[i]:
                continue
            dx, dy = float(d[i, 0]), float(d[i, 1])
            x, y = float(px[i, 0]), float(px[i, 1])
            wpx = width(x, y, dx, dy) if width else self.wpx
            v, k0, k1 = prof.sample(image, x, y, dx, dy)
            hit = prof.find(v, k0, k1, wpx, self.REACH * wpx, look)
            if hit is None:
                continue
            if look is None:
                look = TubeLook(list(hit.inside), list(hit.left), list(hit.right))
            else:
                look.blend(hit, self.LOOK_RATE)
            out[i] = (x - hit.offset_px * dy, y + hit.offset_px * dx)
            seen[i], kinds[i] = True, hit.kind
            contrasts.append(hit.contrast)
        out[0] = self.cal.plane_to_pixels(self.base[None])[0]
        seen[0] = True
        return out, seen, kinds, contrasts


def _along_mean(vals: np.ndarray, half: int) -> np.ndarray:
    """``vals`` (c, m, ...) averaged along axis 1 over ``half`` neighbours either side
    (fewer at the ends)."""
    half = int(half)
    if half <= 0 or vals.shape[1] < 2:
        return vals
    m = vals.shape[1]
    cs = np.concatenate([np.zeros_like(vals[:, :1]), np.cumsum(vals, axis=1)], axis=1)
    lo = np.maximum(np.arange(m) - half, 0)
    hi = np.minimum(np.arange(m) + half + 1, m)
    count = (hi - lo).astype(np.float32).reshape((1, m) + (1,) * (vals.ndim - 2))
    return (cs[:, hi] - cs[:, lo]) / count

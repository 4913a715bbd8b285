"""Cross profiles of the second walk (:mod:`.seen_width_walk`): edge pairs in a colour
profile at the width the tube is seen to have (the first walk's profiles, :mod:`.profiles`,
work at the calibrated width instead).

A cross profile is a strip of parallel lines across the predicted centreline, about one
joint pitch long (0.6 diameters: an open notched tube averages to one silhouette),
sampled in the image's own colours (grey images work too) and summed along the tube. The
tube is found by its two edges, not by a threshold between one global foreground and
background level, so that

* it may be darker or brighter than the background, or differ only in hue
  (``polarity`` auto; dark or bright are only preferred), and shading across the tube or
  a gradient along the table do not move it;
* an edge is a step in colour between the box means on its two sides (a box-difference
  filter 0.15 diameters wide), located at the peak of the step's size to a fraction of a
  pixel; the step's size is the edge contrast in grey levels;
* the tube is the pair of edges of the tube's width whose inside differs from both
  outsides the same way, nearest the prediction; contrast only has to pass
  ``min_contrast`` (a highlight along the tube or a cable behind it has stronger edges
  than the tube's own). A cast shadow beside the tube is told apart by its width (tube and
  shadow together are too wide) and by where it is (beside the prediction, not on it); a
  thin cable or a ruler's edge has no partner edge a diameter away.

When no pair fits, one edge with the tube's colour on its inner side and the known width
may place the tube (the other edge lost against something of the tube's colour), and
:meth:`CrossProfiler.match` finds the tube by its look. Only the strip is read, so the
cost does not grow with the image size. Nothing here imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from scan_ros.tracking.profiles import read_strip

POLARITIES = ('auto', 'dark', 'bright')
STAIRCASE = 0.3


@dataclass
class ProfileHit:
    """The tube in one cross profile (pixels across the profile, colours 0-255)."""

    offset_px: float            # tube centre from the profile's centre, along its normal
    width_px: float
    contrast: float             # geometric mean of the two edge steps [grey levels]
    colours: np.ndarray         # (3 + k, C): inside, just outside the left edge (negative
    #                             offsets), just outside the right edge, then the tube at the
    #                             k shares ``across`` of its width from its centre
    edges: int = 2              # 1: only one edge was seen (the other merged into something),
    #                             0: found by its appearance (see CrossProfiler.match)

    @property
    def inside(self) -> np.ndarray:
        return self.colours[0]


def _dist2(a: list, b: list) -> float:
    """Squared distance of two short colour lists (cheaper than numpy for 3 values)."""
    if len(a) == 3:
        d0, d1, d2 = a[0] - b[0], a[1] - b[1], a[2] - b[2]
        return d0 * d0 + d1 * d1 + d2 * d2
    return sum((x - y) * (x - y) for x, y in zip(a, b, strict=True))


class CrossProfiler:
    """Samples cross profiles and finds the tube in them; no per-frame state."""

    LINES = 7                      # parallel lines per profile, averaged
    WEAK_EDGE = 0.35               # the weaker edge may have this share of min_contrast
    MAX_PEAKS = 8                  # strongest edge candidates considered per profile

    def __init__(self, diameter_px: float, step_px: float, min_contrast: float,
                 polarity: str = 'auto', across: tuple[float, ...] = (0.0,)) -> None:
        if polarity not in POLARITIES:
            raise ValueError(f'polarity must be one of {", ".join(POLARITIES)}')
        d = float(diameter_px)
        self.diameter_px = d
        self.across = np.asarray(across, np.float64)
        self._across_list = [float(f) for f in across]
        self.min_contrast = float(min_contrast)
        self.polarity = polarity
        self.half = 1.6 * d + 4.0                       # half length of a profile [px]
        spacing = 0.5 if d < 16 else min(1.5, d / 32.0)
        n = int(min(160, max(24, np.ceil(2 * self.half / spacing))))
        s = np.linspace(-self.half, self.half, n).astype(np.float32)
        self.n = n
        self.ds = float(s[1] - s[0])
        self.s = s
        # along the tube the strip spans about one joint pitch (0.6 diameters), so that an
        # open notched tube averages to one silhouette
        a = 0.3 * d
        o = np.linspace(-a, a, self.LINES).astype(np.float32)
        self._along = float(a)                          # half the strip's length along
        self._line_gap = float(o[1] - o[0]) if self.LINES > 1 else 0.0
        # box half-width of the step detector, in samples
        self.h = h = int(max(1, round(0.15 * d / self.ds)))
        self._kernel = np.array([-1.0] * h + [0.0] + [1.0] * h, np.float32)[:, None]

    @property
    def along_half(self) -> float:
        """Half the strip's extent along the tube [px]."""
        return self._along

    # --- sampling -----------------------------------------------------------------------
    def sample(self, image: np.ndarray, cx: float, cy: float, dx: float, dy: float
               ) -> tuple[np.ndarray, int, int]:
        """Profile across direction (dx, dy) at (cx, cy): (n, C) sums of the lines' colours
        and the index range [k0, k1) of samples that lie inside the image."""
        return read_strip(image, cx, cy, dx, dy, self.n, self.LINES, self.half, self._along,
                          self.ds, self._line_gap)

    # --- edges --------------------------------------------------------------------------
    def steps(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box-difference steps of a profile of line sums ``v`` (n, C).

        Returns the (n, C) step vectors (box sums: ``h`` samples after k minus the ``h``
        before; meaningful for h <= k < n - h) and the (n,) squared step sizes;
        ``sqrt(size2) * step_scale(C)`` is the step in grey levels.
        """
        step = cv2.filter2D(v, -1, self._kernel, borderType=cv2.BORDER_REPLICATE)
        if step.ndim == 1:
            step = step[:, None]
        return step, np.einsum('ij,ij->i', step, step)

    def step_scale(self, channels: int) -> float:
        """Factor from a box-sum step size to grey levels (RMS over the channels)."""
        return 1.0 / (self.h * self.LINES * math.sqrt(channels))

    def locate(self, v: np.ndarray, k0: int = 0, k1: int | None = None,
               predicted_px: float = 0.0, width_px: float | None = None,
               reach: float = 0.3, colours: np.ndarray | None = None) -> ProfileHit | None:
        """The tube in profile ``v`` (line sums from :meth:`sample`) near ``predicted_px``.

        ``width_px`` is the width expected (the tube's recent width; default its diameter);
        ``reach`` how far from the prediction its centre may be [diameters]. With the
        tube's running ``colours`` (inside, left, right, ...: see :class:`ProfileHit`) and
        its width, one edge may do when the other one is lost against something of the
        tube's colour (a white ruler behind a white tube, its own shadow touching it): the
        edge must be where the tube's edge is expected, step between the same colours as
        before, with the tube's colour inside.
        None when no pair of edges about that far apart with ``min_contrast`` is there.
        """
        n, h = self.n, self.h
        k1 = n if k1 is None else k1
        step, size2 = self.steps(v)
        lo, hi = max(k0 + h, 1), min(k1 - h - 1, n - 1)
        if hi - lo < 2:
            return None
        scale = self.step_scale(v.shape[1])
        weak = self.WEAK_EDGE * self.min_contrast
        floor2 = (weak / scale) ** 2
        d = size2[lo - 1:hi + 1]
        mid = d[1:-1]
        peak = mid >= d[:-2]
        peak &= mid > d[2:]
        peak &= mid >= floor2
        found = lo + np.flatnonzero(peak)
        if colours is not None and len(found) == 1:
            found = np.array([found[0], found[0]])   # one edge: see _one_edge
        if len(found) > self.MAX_PEAKS:
            found = np.sort(found[np.argsort(size2[found])[-self.MAX_PEAKS:]])
        peaks = found.tolist()
        count = len(peaks)
        if count < 2:
            return None
        sq = size2.tolist()
        sizes, pos_px = [], []
        ds, half = self.ds, self.half
        for k in peaks:
            a, b, c = math.sqrt(sq[k - 1]), math.sqrt(sq[k]), math.sqrt(sq[k + 1])
            den = a - 2.0 * b + c
            frac = 0.5 * (a - c) / den if den < 0 else 0.0
            frac = -0.5 if frac < -0.5 else (0.5 if frac > 0.5 else frac)
            sizes.append(b * scale)
            pos_px.append((k + frac) * ds - half)
        width = self.diameter_px if width_px is None else float(width_px)
        g = step[peaks].tolist()
        gsum = [sum(x) for x in g] if self.polarity != 'auto' else None
        lo_w, hi_w = 0.7 * width, 1.4 * width
        polarity = self.polarity
        # the width seen along the walk is known to a few percent: a pair 10 % wider is a
        # tube with its shadow or a cable alongside, not the tube
        spread_w = (0.12 if width_px is None else 0.08) * width
        reach, spread_c = reach * self.diameter_px, 0.15 * self.diameter_px
        best, best_score = None, 0.0
        for i in range(count - 1):
            pi, gi = pos_px[i], g[i]
            for j in range(i + 1, count):
                wij = pos_px[j] - pi
                if wij < lo_w:
                    continue
                if wij > hi_w:
                    break
                # polarity on average over both sides, and only preferred: the background
                # behind a tube changes along it (a white ruler behind part of a white tube)
                wrong_way = False
                if polarity != 'auto':
                    rise = gsum[i] - gsum[j]          # (inside - left) + (inside - right)
                    wrong_way = (rise >= 0) if polarity == 'dark' else (rise <= 0)
                # the inside differs from both outsides the same way (shading and a shadow
                # on one side change how much, not which way); else it lies between them in
                # colour: a tube in front of an edge (a ruler's, a shadow's) looks like that,
                # and so does a step between two backgrounds: taken only if nothing better
                off = 0.5 * (pi + pos_px[j]) - predicted_px
                if abs(off) > reach:
                    continue
                lo_c = min(sizes[i], sizes[j])
                if lo_c < weak:
                    continue
                between = sum(x * y for x, y in zip(gi, g[j], strict=True)) >= 0.0
                contrast = math.sqrt(sizes[i] * sizes[j])
                # where and how wide decide; contrast only a little (a highlight along the
                # tube or a cable behind it has stronger edges than the tube's own)
                score = math.sqrt(contrast) * math.exp(-((wij - width) / spread_w) ** 2
                                            - (off / spread_c) ** 2)
                if between:
                    score *= STAIRCASE
                if wrong_way:
                    score *= 0.3
                if score > best_score:
                    best, best_score = (i, j, wij, contrast), score
        pair = None if best is None or best[3] < self.min_contrast else \
            self._pair_hit(v, peaks, pos_px, best)
        if colours is not None and width_px is not None and (
                pair is None or not self.consistent(pair, colours, width)):
            single = self._one_edge(v, step, peaks, pos_px, predicted_px, width, reach,
                                    spread_c, colours)
            if single is not None:
                return single
        return pair

    def consistent(self, hit: ProfileHit, colours: np.ndarray, width: float) -> bool:
        """The hit continues the tube: its width, and its inside the tube's colour."""
        if abs(hit.width_px - width) > 0.08 * width:
            return False
        inside, left, right = colours[:3].tolist()
        own = hit.colours[0].tolist()
        contrast2 = max(_dist2(left, inside), _dist2(right, inside),
                        (2.5 * self.min_contrast) ** 2)
        return _dist2(own, inside) <= 0.25 * contrast2

    def _pair_hit(self, v: np.ndarray, peaks: list, pos_px: list, best: tuple) -> ProfileHit:
        """The hit of a chosen pair, with its colours read off box means of the profile."""
        n, h, ds, half = self.n, self.h, self.ds, self.half
        i, j, wij, contrast = best
        pa, pb = peaks[i], peaks[j]
        centre = 0.5 * (pos_px[i] + pos_px[j])
        # colours: the tube's middle (a box 0.3 D wide: a highlight along it is averaged in),
        # one box beyond each edge, and the tube across at fixed shares of its width (its
        # shading and highlights: what each axial line should see on the tube at its end)
        top = n - 1
        a0, a1 = pa + h, pb - h + 1                       # the tube between its edge zones
        if a1 <= a0:
            a0, a1 = (pa + pb) // 2, (pa + pb) // 2 + 1
        b0, b1 = max(pa - 2 * h, 0), max(pa - h, 1)       # a box beyond each edge
        c0, c1 = min(pb + h + 1, top - 1), min(pb + 2 * h + 1, top)
        b1, a0 = min(b1, a0), max(a0, b1)
        a1, c0 = min(a1, c0), max(c0, a1)
        if b0 >= b1:
            b0 = max(b1 - 1, 0)
        sums = np.add.reduceat(v, [b0, b1, a0, a1, c0, c1], axis=0)[[2, 0, 4]]
        counts = np.array([[a1 - a0], [b1 - b0], [c1 - c0]], np.float32)
        across = [min(max(int(round((centre + half + f * wij) / ds)), 0), top)
                  for f in self._across_list]
        colours = np.concatenate([sums / np.maximum(counts, 1.0), v[across]]) \
            * (1.0 / self.LINES)
        return ProfileHit(centre, wij, contrast, colours)

    def _one_edge(self, v: np.ndarray, step: np.ndarray, peaks: list, pos_px: list,
                  predicted_px: float, width: float, reach: float, spread_c: float,
                  colours: np.ndarray) -> ProfileHit | None:
        """The tube from a single edge, or None (see :meth:`locate`).

        The edge must be where one of the tube's edges is expected, clearly stronger than
        ``min_contrast``, with the tube's colour on its inner side over the tube's width
        and something else on its outer side: what is beyond may have changed (the tube
        leaving a ruler behind it) and the other edge be lost against it.
        """
        n, h, ds, half = self.n, self.h, self.ds, self.half
        inside = colours[0]
        unit = 1.0 / (h * self.LINES)                 # box sums -> colour steps
        inv = 1.0 / self.LINES
        least = 2.0 * self.min_contrast * math.sqrt(len(inside))
        best, best_score = None, 0.0
        for idx, k in enumerate(dict.fromkeys(peaks)):
            gn = float(np.linalg.norm(step[k])) * unit
            if gn < least:
                continue
            for sign in (0.5, -0.5):                   # left edge: the tube to its right
                centre = pos_px[idx] + sign * width
                off = centre - predicted_px
                if abs(off) > max(reach, 0.5 * self.diameter_px):
                    continue
                # the tube's colour from this edge to the middle, not beyond the edge
                a = k + 1 if sign > 0 else max(k - int(0.5 * width / ds), 0)
                b = min(k + int(0.5 * width / ds), n) if sign > 0 else k
                outer = v[max(k - 2 * h, 0):max(k - 1, 1)] if sign > 0 else v[k + 2:k + 2 * h + 1]
                if b - a < 2 or len(outer) == 0:
                    continue
                tube_side = v[a:b].mean(axis=0) * inv
                if float(np.linalg.norm(tube_side - inside)) > 0.3 * gn:
                    continue
                if float(np.linalg.norm(outer.mean(axis=0) * inv - inside)) < 0.6 * gn:
                    continue
                score = math.exp(-(off / spread_c) ** 2) * math.sqrt(gn)
                if score > best_score:
                    best, best_score = (centre, gn), score
        if best is None:
            return None
        centre, gn = best
        across = np.clip(np.rint((centre + half + self.across * width) / ds), 0, n - 1)
        out = np.vstack([v[int(np.clip(round((centre + half) / ds), 0, n - 1))][None],
                         v[across.astype(int)]]) * inv
        hit_colours = np.vstack([out[:1], colours[1:3], out[1:]])
        return ProfileHit(centre, width, gn / math.sqrt(len(inside)), hit_colours, edges=1)

    # --- appearance ---------------------------------------------------------------------
    def template(self, v: np.ndarray, hit: ProfileHit) -> np.ndarray | None:
        """The tube's look across it, edges and a margin included: (m, C) colours around
        the hit's centre, for :meth:`match` (None if the profile does not reach that far)."""
        c = (hit.offset_px + self.half) / self.ds
        m = int(round(0.75 * hit.width_px / self.ds))
        a, b = int(round(c)) - m, int(round(c)) + m + 1
        if a < 0 or b > self.n:
            return None
        return v[a:b] * (1.0 / self.LINES)

    def match(self, v: np.ndarray, k0: int, k1: int, template: np.ndarray,
              predicted_px: float, reach: float, least: float = 0.85
              ) -> tuple[float, float] | None:
        """(centre offset, correlation) of the profile part that looks most like
        ``template``, within ``reach`` diameters of the prediction; None below ``least``.

        Normalised cross-correlation over all colour channels: a change of brightness
        along the tube does not matter, its pattern (edges, highlight, shading) does.
        Where neither edge pair nor single edge is trusted, this keeps the walk on the
        tube (the points it gives are marked as such).
        """
        m = len(template)
        t = template - template.mean(axis=0)
        tn = float(np.sqrt(np.einsum('ij,ij->', t, t)))
        if tn < self.min_contrast * math.sqrt(t.size):
            return None
        half_m = m // 2
        centre = (predicted_px + self.half) / self.ds
        r = int(reach * self.diameter_px / self.ds)
        lo = max(int(round(centre)) - r - half_m, k0)
        hi = min(int(round(centre)) + r + half_m + 1, k1)
        if hi - lo < m:
            return None
        win = np.lib.stride_tricks.sliding_window_view(v[lo:hi] * (1.0 / self.LINES), m,
                                                       axis=0)   # (k, C, m)
        w = win - win.mean(axis=2, keepdims=True)
        num = np.einsum('kcm,mc->k', w, t)
        den = np.sqrt(np.einsum('kcm,kcm->k', w, w)) * tn
        ncc = num / np.maximum(den, 1e-9)
        j = int(np.argmax(ncc))
        if ncc[j] < least:
            return None
        # sub-sample peak
        frac = 0.0
        if 0 < j < len(ncc) - 1:
            a, b, c = ncc[j - 1], ncc[j], ncc[j + 1]
            den2 = a - 2 * b + c
            if den2 < 0:
                frac = float(np.clip(0.5 * (a - c) / den2, -0.5, 0.5))
        pos = lo + j + frac + half_m
        return pos * self.ds - self.half, float(ncc[j])

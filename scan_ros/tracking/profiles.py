"""Where the tube crosses a short strip across it, given the width it must have there.

A cross profile is a strip of parallel lines across the predicted centreline, about one
joint pitch long (0.6 diameters: an open notched tube averages to one silhouette), sampled
in the image's own colours (grey images work too) and averaged along the tube. Edges are
steps in colour between box means on either side (a box-difference filter 0.15 diameters
wide), located at the peak of the step's size to a fraction of a pixel.

The tube's width in the image is known: the manipulator's diameter seen through the
calibration at that place and in that direction. So the tube is

* a **pair** of edges about that far apart (-12 % to +12 %) whose inside differs from both
  outsides (darker, brighter, or only in hue: no global polarity is assumed; ``dark`` or
  ``bright`` only prefer one), nearest the prediction. A pair clearly narrower than the
  tube has one edge inside the tube: its shaded side merging into a background of its own
  colour (a white tube lit from one side on dark cloth), where the step the filter finds is
  the shading across the tube, not its outline. Then the centre is placed from the
  stronger edge and the known width, not halfway between the two;
* or one **edge** of the tube's kind, where the other one is lost altogether: the tube's
  colour on its inner side, what was beside the tube on its outer side; its centre is the
  known width away;
* or, with neither, the **band** of the tube's width that differs most from what lies
  beside the tube (an open notched tube on a background of its own colour has weak outer
  edges and strong ones inside; the strip averages its notches into a band of mixed
  colours).

Which candidate continues the tube decides on the tube's look so far (``TubeLook``: its
inside and the background on either side, running means along the walk): a cable across it,
a ruler behind it or its shadow beside it do not look like the tube between two edges a
tube's width apart. A profile whose inside alone differs (edges and both sides as before)
is the tube with something painted on it (a marker dot) and is taken without learning its
colour. Only the strip is read, so the cost does not grow with the image size; the few
candidates of a profile are weighed in plain Python (cheaper than numpy on a handful of
numbers). Nothing here imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

POLARITIES = ('auto', 'dark', 'bright')
NONE, SINGLE, ANCHORED, PAIR, BAND = -1, 0, 1, 2, 3   # how a profile placed the tube


def _d2(a: list, b: list) -> float:
    """Mean squared difference of two colours (lists of 1 or 3 channels)."""
    if len(a) == 3:
        x, y, z = a[0] - b[0], a[1] - b[1], a[2] - b[2]
        return (x * x + y * y + z * z) * (1.0 / 3.0)
    x = a[0] - b[0]
    return x * x


def _mix(a: list, b: list, rate: float) -> list:
    """``a`` moved by ``rate`` towards ``b`` (colours of 1 or 3 channels; once per profile,
    three colours written out)."""
    keep = 1.0 - rate
    if len(a) == 3 and len(b) == 3:
        return [keep * a[0] + rate * b[0], keep * a[1] + rate * b[1],
                keep * a[2] + rate * b[2]]
    return [keep * x + rate * y for x, y in zip(a, b, strict=True)]


def read_strip(image: np.ndarray, cx: float, cy: float, dx: float, dy: float, n: int,
               lines: int, half: float, along: float, ds: float, line_gap: float,
               mean: bool = False) -> tuple[np.ndarray, int, int]:
    """A strip of ``lines`` parallel lines of ``n`` samples across direction (dx, dy),
    centred on (cx, cy), ``2 half`` long and ``2 along`` wide [px]: the (n, C) float32
    sums (``mean``: means) of the lines' colours and the index range [k0, k1) of samples
    whose lines all lie inside the image (one warpAffine reads the whole strip)."""
    # strip sample (k, l) -> image point
    ox, oy = cx + half * dy - along * dx, cy - half * dx - along * dy
    m = np.array([[-dy * ds, dx * line_gap, ox], [dx * ds, dy * line_gap, oy]], np.float64)
    raw = cv2.warpAffine(image, m, (n, lines), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    # (REDUCE_AVG: the same numbers as the float32 sums times float32(1 / lines), checked
    # for every sum of 7 lines of 8 bits, in one call)
    v = cv2.reduce(raw.reshape(lines, -1), 0, cv2.REDUCE_AVG if mean else cv2.REDUCE_SUM,
                   dtype=cv2.CV_32F).reshape(n, -1)
    h, w = image.shape[:2]
    # the strip's corners (plain floats: cheaper than testing every sample)
    ux, uy = -dy * 2 * half, dx * 2 * half
    vx, vy = dx * 2 * along, dy * 2 * along
    xs = (ox, ox + ux, ox + vx, ox + ux + vx)
    ys = (oy, oy + uy, oy + vy, oy + uy + vy)
    if min(xs) >= 0.0 and min(ys) >= 0.0 and max(xs) <= w - 1 and max(ys) <= h - 1:
        return v, 0, n
    k = np.arange(n)
    ok = np.ones(n, bool)
    for line in (0.0, 2 * along):
        x = ox + line * dx - k * ds * dy
        y = oy + line * dy + k * ds * dx
        ok &= (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return v, 0, 0
    return v, int(idx[0]), int(idx[-1]) + 1


@dataclass(slots=True)
class TubeLook:
    """Running colours of the tube (inside) and of what lies left and right of it."""

    inside: list
    left: list
    right: list
    contrast: float = 0.0       # the larger of the tube's two steps to its sides [grey]

    def __post_init__(self) -> None:
        self.contrast = math.sqrt(max(_d2(self.inside, self.left),
                                      _d2(self.inside, self.right)))

    def blend(self, hit: ProfileHit, rate: float) -> None:
        """Move the running colours towards a profile's (not the inside if it is painted)."""
        if not hit.painted:
            self.inside = _mix(self.inside, hit.inside, rate)
        self.left = _mix(self.left, hit.left, rate)
        self.right = _mix(self.right, hit.right, rate)
        self.contrast = math.sqrt(max(_d2(self.inside, self.left),
                                      _d2(self.inside, self.right)))


@dataclass(slots=True)
class ProfileHit:
    """The tube in one cross profile (pixels across the profile, colours 0-255)."""

    offset_px: float            # tube centre from the profile's centre, along its normal
    width_px: float             # distance of the two edges found (the known width: one edge)
    contrast: float             # tube to background [grey levels]
    inside: list                # mean colour of the tube
    left: list                  # just beyond its left edge (negative offsets)
    right: list                 # just beyond its right edge
    kind: int = PAIR            # SINGLE, ANCHORED, PAIR or BAND
    score: float = 0.0
    painted: bool = False       # inside unlike the tube's so far, all else as before


class CrossProfiler:
    """Samples cross profiles and finds the tube in them; no per-frame state."""

    LINES = 7                      # parallel lines per profile, averaged
    WEAK_EDGE = 0.35               # the weaker edge may have this share of min_contrast
    PEAKS = 8                      # strongest edge candidates considered per profile
    NARROW = 0.95                  # a pair narrower than this share of the width is shaded
    WIDTH_RANGE = (0.88, 1.12)     # pair widths considered, shares of the known width
    STAIRCASE = 0.3                # weight of a pair whose inside lies between its outsides
    SPREAD = 0.15                  # prior on the centre's offset from the prediction [D]

    def __init__(self, diameter_px: float, min_contrast: float, polarity: str = 'auto'
                 ) -> None:
        if polarity not in POLARITIES:
            raise ValueError(f'polarity must be one of {", ".join(POLARITIES)}')
        d = float(diameter_px)
        self.diameter_px = d
        self.min_contrast = float(min_contrast)
        self.polarity = polarity
        self.half = 1.6 * d + 4.0                       # half length of a profile [px]
        spacing = 0.5 if d < 16 else min(1.5, d / 32.0)
        n = int(min(160, max(24, np.ceil(2 * self.half / spacing))))
        self.n = n
        self.ds = 2.0 * self.half / (n - 1)
        self.x = np.arange(n) * self.ds - self.half     # sample offsets across [px]
        # along the tube the strip spans about one joint pitch (0.6 diameters), so that an
        # open notched tube averages to one silhouette
        self._along = 0.3 * d
        self._line_gap = 2.0 * self._along / (self.LINES - 1)
        # box half-width of the step detector, in samples
        self.h = h = int(max(1, round(0.15 * d / self.ds)))
        # (a row: the profile is filtered as one image row, see steps)
        self._kernel = np.array([-1.0] * h + [0.0] + [1.0] * h, np.float32)[None, :] / h

    @property
    def along_half(self) -> float:
        """Half the strip's extent along the tube [px]."""
        return self._along

    # --- sampling -----------------------------------------------------------------------
    def sample(self, image: np.ndarray, cx: float, cy: float, dx: float, dy: float
               ) -> tuple[np.ndarray, int, int]:
        """Profile across direction (dx, dy) at (cx, cy): (n, C) mean colours of the lines
        and the index range [k0, k1) of samples whose lines all lie inside the image."""
        return read_strip(image, cx, cy, dx, dy, self.n, self.LINES, self.half,
                          self._along, self.ds, self._line_gap, mean=True)

    # --- edges --------------------------------------------------------------------------
    def steps(self, v: np.ndarray) -> np.ndarray:
        """Box-difference step sizes (n,) of a profile (n, C) in grey levels (RMS over the
        channels; meaningful for h <= index < n - h)."""
        # filtered as one image row of n pixels, not a column of n rows: the same numbers,
        # in less than half the time
        n, ch = v.shape
        step = cv2.filter2D(v.reshape(1, n, ch), -1, self._kernel,
                            borderType=cv2.BORDER_REPLICATE).reshape(n, ch)
        size = np.einsum('ij,ij->i', step, step)
        size *= 1.0 / step.shape[1]             # in place: the same float32 arithmetic
        return np.sqrt(size, out=size)

    def edges(self, size: np.ndarray, k0: int, k1: int) -> tuple[list, list]:
        """The strongest peaks of the step size above the weak-edge floor, in increasing
        position: (offsets [px] to a fraction of a sample, step sizes)."""
        h = self.h
        lo, hi = max(k0 + h, 1), min(k1 - h - 1, self.n - 1)
        if hi - lo < 2:
            return [], []
        d = size[lo - 1:hi + 1]
        rise = d[1:] >= d[:-1]          # rise[i]: d[i + 1] at least d[i] (sizes are finite)
        # rising into i + 1 and not out of it (True > False), high enough; peak i is sample
        # lo + i (ndarray methods: no numpy function wrappers)
        peak = np.greater(rise[:-1], rise[1:])
        peak &= d[1:-1] >= self.WEAK_EDGE * self.min_contrast
        found = peak.nonzero()[0]
        if len(found) > self.PEAKS:
            found = np.sort(found[np.argsort(d[found + 1])[-self.PEAKS:]])
        # the few numbers read as Python floats (a memoryview converts only those)
        sq = memoryview(d)
        pos, sizes = [], []
        ds, half = self.ds, self.half
        for i in found.tolist():
            k = lo + i
            a, b, c = sq[i], sq[i + 1], sq[i + 2]
            den = a - 2.0 * b + c
            frac = 0.5 * (a - c) / den if den < 0 else 0.0
            pos.append((k + (-0.5 if frac < -0.5 else (0.5 if frac > 0.5 else frac))) * ds
                       - half)
            sizes.append(b)
        return pos, sizes

    # --- the tube -----------------------------------------------------------------------
    def find(self, v: np.ndarray, k0: int, k1: int, width_px: float, reach_px: float,
             look: TubeLook | None = None) -> ProfileHit | None:
        """The tube in profile ``v`` (from :meth:`sample`) within ``reach_px`` of its
        centre, ``width_px`` wide; None if nothing there is the tube (see the module docs).
        ``look`` (the tube so far) is needed for single edges, bands and painted stretches.
        """
        size = self.steps(v)
        pos, sizes = self.edges(size, k0, k1)
        if not pos and look is None:
            return None
        n, ch = v.shape
        # cumulative sums along the profile from a zero row on, in float64: cv2.integral of
        # the profile as one image row (the same sequential sums as numpy's cumsum, zero
        # row included, in a third of the time); a memoryview reads the few numbers a box
        # needs as Python floats (converting all of them to a list costs more)
        cs = memoryview(cv2.integral(v.reshape(1, n, ch), sdepth=cv2.CV_64F)[1].ravel())
        inv, half = 1.0 / self.ds, self.half

        def box(a_px: float, b_px: float) -> list | None:
            """Mean colour over the samples from a_px to b_px [px] (inside [k0, k1))."""
            a = int((a_px + half) * inv + 0.5)
            b = int((b_px + half) * inv + 0.5)
            a = k0 if a < k0 else (k1 if a > k1 else a)
            b = k0 if b < k0 else (k1 if b > k1 else b)
            if b - a < 1:
                return None
            s = 1.0 / (b - a)
            a, b = a * ch, b * ch
            if ch == 3:
                return [(cs[b] - cs[a]) * s, (cs[b + 1] - cs[a + 1]) * s,
                        (cs[b + 2] - cs[a + 2]) * s]
            return [(cs[b + i] - cs[a + i]) * s for i in range(ch)]

        w = float(width_px)
        best = self._pairs(box, pos, sizes, w, reach_px, look) if len(pos) > 1 else None
        if look is None:
            return best
        if best is None:
            best = self._band(v, k0, k1, w, reach_px, look)
        if best is None or best.kind != PAIR:
            single = self._singles(box, pos, w, reach_px, look)
            if single is not None and (best is None or single.score > best.score):
                best = single
        return best

    def _pairs(self, box, pos: list, sizes: list, w: float, reach: float,
               look: TubeLook | None) -> ProfileHit | None:
        """The best pair of edges a tube's width apart (see the module docs)."""
        floor = self.min_contrast
        weak = self.WEAK_EDGE * floor
        lo_w, hi_w = self.WIDTH_RANGE[0] * w, self.WIDTH_RANGE[1] * w
        spread = self.SPREAD * self.diameter_px
        m = 0.15 * w
        tube = max(look.contrast, 2.5 * floor) if look is not None else 0.0
        best, best_score = None, 0.0
        count = len(pos)
        for i in range(count - 1):
            a = pos[i]
            for j in range(i + 1, count):
                b = pos[j]
                wij = b - a
                if wij < lo_w:
                    continue
                if wij > hi_w:
                    break
                if abs(0.5 * (a + b)) > reach + 0.5 * abs(w - wij):
                    continue
                inside, left, right = box(a + m, b - m), box(a - 2.5 * m, a - m), \
                    box(b + m, b + 2.5 * m)
                if inside is None or left is None or right is None:
                    continue
                cl2, cr2 = _d2(inside, left), _d2(inside, right)
                if min(cl2, cr2) < weak * weak or cl2 * cr2 < floor ** 4:
                    continue
                # one side merging into the background (the pair clearly narrower than the
                # tube): the centre from the stronger edge and the known width
                narrow = wij < self.NARROW * w
                if narrow:
                    centre = a + 0.5 * w if cl2 * sizes[i] ** 2 >= cr2 * sizes[j] ** 2 \
                        else b - 0.5 * w
                else:
                    centre = 0.5 * (a + b)
                if abs(centre) > reach:
                    continue
                painted = False
                if look is not None and _d2(inside, look.inside) > 0.25 * tube * tube:
                    # the tube with something on it: its edges at the known width, both
                    # sides as they were
                    if abs(wij - w) <= 0.05 * w and \
                            _d2(left, look.left) <= 0.0625 * tube * tube and \
                            _d2(right, look.right) <= 0.0625 * tube * tube:
                        painted = True
                    else:
                        continue
                gi, gl, gr = sum(inside), sum(left), sum(right)
                score = math.sqrt(math.sqrt(math.sqrt(cl2 * cr2)))
                # the inside lies between its outsides: a tube in front of an edge (a
                # ruler's, a shadow's) looks like that, and so does a step between two
                # backgrounds
                if (gi - gl) * (gi - gr) < 0.0 and \
                        sum((x - y) * (x - z)
                            for x, y, z in zip(inside, left, right, strict=True)) < 0.0:
                    score *= self.STAIRCASE
                if self.polarity != 'auto' and (gi < 0.5 * (gl + gr)) != \
                        (self.polarity == 'dark'):
                    score *= 0.3
                score *= math.exp(-((wij - w) / (0.06 * w)) ** 2 - (centre / spread) ** 2)
                if score > best_score:
                    best_score = score
                    best = ProfileHit(centre, wij, math.sqrt(math.sqrt(cl2 * cr2)), inside,
                                      left, right, ANCHORED if narrow else PAIR, score,
                                      painted)
        return best

    def _singles(self, box, pos: list, w: float, reach: float, look: TubeLook
                 ) -> ProfileHit | None:
        """The tube beside one edge: the tube's colour on its inner side, what was beside
        the tube on its outer side; its centre the known width away."""
        tube2 = max(look.contrast, 2.5 * self.min_contrast) ** 2
        least2 = (2.0 * self.min_contrast) ** 2
        spread = self.SPREAD * self.diameter_px
        best, best_score = None, 0.0
        for e in pos:
            for side in (-1.0, 1.0):          # -1: a left edge (the tube right of it)
                centre = e - side * 0.5 * w
                if abs(centre) > reach:
                    continue
                if side < 0:
                    inner, outer, beside = box(e + 0.1 * w, e + 0.45 * w), \
                        box(e - 0.4 * w, e - 0.1 * w), look.left
                else:
                    inner, outer, beside = box(e - 0.45 * w, e - 0.1 * w), \
                        box(e + 0.1 * w, e + 0.4 * w), look.right
                if inner is None or outer is None:
                    continue
                step2 = _d2(inner, outer)
                if step2 < least2 or _d2(inner, look.inside) > 0.09 * tube2 or \
                        _d2(outer, beside) > 0.09 * tube2:
                    continue
                score = 0.5 * math.sqrt(math.sqrt(math.sqrt(step2))) * \
                    math.exp(-(centre / spread) ** 2)
                if score > best_score:
                    best_score = score
                    left, right = (outer, look.right) if side < 0 else (look.left, outer)
                    best = ProfileHit(centre, w, math.sqrt(step2), inner, left, right,
                                      SINGLE, score)
        return best

    def _band(self, v: np.ndarray, k0: int, k1: int, w: float, reach: float,
              look: TubeLook) -> ProfileHit | None:
        """The band of the tube's width that differs most from what lies beside the tube,
        where no pair of edges is."""
        n, ds, half = self.n, self.ds, self.half
        ch = v.shape[1]
        mid = (n - 1) // 2
        ref = np.empty((n, ch), np.float32)
        ref[:mid + 1] = look.left
        ref[mid + 1:] = look.right
        diff = v - ref
        cap = max(0.5 * look.contrast, 2.0 * self.min_contrast)
        f = np.minimum(np.sqrt(np.einsum('ij,ij->i', diff, diff) * (1.0 / ch)), cap)
        f[:k0] = 0.0
        f[k1:] = 0.0
        cf = np.concatenate([[0.0], np.cumsum(f)])
        hw = int(round(0.5 * w / ds))
        fl = max(1, int(round(0.3 * w / ds)))
        r = int(reach / ds)
        c = np.arange(max(mid - r, hw + fl), min(mid + r, n - hw - fl - 1) + 1)
        if len(c) == 0:
            return None
        inner = (cf[c + hw + 1] - cf[c - hw]) * (1.0 / (2 * hw + 1))
        outer = (cf[c - hw] - cf[c - hw - fl] + cf[c + hw + 1 + fl] - cf[c + hw + 1]) * \
            (0.5 / fl)
        score = (inner - outer) * (1.0 / cap)
        j = int(np.argmax(score))
        top = float(score[j])
        if top < 0.5:
            return None
        # the middle of the plateau (a band narrower than the tube fits anywhere along it)
        centre = float(np.mean(c[score >= top - 0.02])) * ds - half
        a, b = int(c[j]) - hw, int(c[j]) + hw + 1
        inside = (v[a:b].mean(axis=0)).tolist()
        return ProfileHit(centre, w, top * cap, inside, list(look.left), list(look.right),
                          BAND, 0.3 * top)

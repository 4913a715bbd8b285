"""Find a coloured tip marker (a painted bead) by hue, coarse-to-fine.

The whole frame is searched at reduced resolution (cheap at 1080p), then the best blob is
measured at full resolution in a small window: its centroid and its area. A blob much
smaller than the bead's expected size (under ``MIN_AREA`` of it: lighting and JPEG colour
subsampling already take some of a painted dot's saturated area) is a partly hidden
marker and is not trusted.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# hue of each marker colour [deg, 0-360]
MARKER_HUE_DEG = {'red': 0.0, 'orange': 30.0, 'yellow': 58.0, 'green': 125.0,
                  'cyan': 185.0, 'blue': 225.0, 'magenta': 300.0}
MARKER_COLORS = ('none', *MARKER_HUE_DEG)


@dataclass
class MarkerHit:
    centre_px: np.ndarray     # (2,) centroid in image pixels
    area_ratio: float         # seen area / expected area of the bead


class MarkerFinder:
    """Hue/saturation/value thresholds for one marker colour and bead size."""

    MIN_AREA = 0.45     # seen share of the bead's area below which it counts as hidden

    def __init__(self, color: str, diameter_px: float, hue_tolerance_deg: float = 20.0,
                 min_saturation: int = 90, min_value: int = 60) -> None:
        if color not in MARKER_HUE_DEG:
            raise ValueError(f'unknown marker colour {color!r}')
        h = MARKER_HUE_DEG[color] / 2.0                 # OpenCV hue is 0-180
        tol = hue_tolerance_deg / 2.0
        lo, hi = h - tol, h + tol
        self._ranges = []
        for a, b in ((lo, hi), (lo + 180, hi + 180), (lo - 180, hi - 180)):
            a, b = max(a, 0.0), min(b, 179.0)
            if a <= b:
                self._ranges.append((np.array([a, min_saturation, min_value], np.float64),
                                     np.array([b, 255, 255], np.float64)))
        self.diameter_px = float(diameter_px)
        self.expected_area = np.pi * (diameter_px / 2.0) ** 2
        self._factor = int(np.clip(diameter_px // 8, 1, 8))

    def _mask(self, bgr: np.ndarray) -> np.ndarray:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = None
        for lo, hi in self._ranges:
            m = cv2.inRange(hsv, lo, hi)
            mask = m if mask is None else cv2.bitwise_or(mask, m)
        return mask

    def find(self, bgr: np.ndarray, hint_px: np.ndarray | None = None
             ) -> tuple[MarkerHit | None, str]:
        """The marker's centroid, or None and the reason."""
        if bgr.ndim != 3:
            return None, 'marker needs a colour image'
        f = self._factor
        h, w = bgr.shape[:2]
        small = bgr if f == 1 else cv2.resize(bgr, (w // f, h // f),
                                              interpolation=cv2.INTER_NEAREST)
        min_area = 0.2 * self.expected_area / (f * f)
        hint = None if hint_px is None else np.asarray(hint_px, float) / f
        box = None if hint is None else self._near_hint(small, hint, min_area)
        if box is None:
            mask = self._mask(small)
            count, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
            cand = [i for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] >= min_area]
            if not cand:
                return None, 'marker not seen'
            if hint is not None:
                best = min(cand, key=lambda i: float(np.linalg.norm(cents[i] - hint)))
            else:
                best = max(cand, key=lambda i: stats[i, cv2.CC_STAT_AREA])
            box = stats[best, :4]
        x, y, bw, bh = box
        pad = int(np.ceil(0.5 * self.diameter_px)) + 2 * f
        x0, y0 = max(0, x * f - pad), max(0, y * f - pad)
        x1, y1 = min(w, (x + bw) * f + pad), min(h, (y + bh) * f + pad)
        patch = bgr[y0:y1, x0:x1]
        roi = self._mask(patch)
        n, labels, st, _ = cv2.connectedComponentsWithStats(roi, connectivity=8)
        if n < 2:
            return None, 'marker not seen'
        k = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
        area = float(st[k, cv2.CC_STAT_AREA])
        # the centre is weighed over the blob dilated twice by 3x3: only its bounding box
        # grown by 2 pixels is read (the rest of the patch has no weight)
        bx, by, bw, bh = st[k, :4].tolist()
        px0, py0 = max(bx - 2, 0), max(by - 2, 0)
        px1, py1 = min(bx + bw + 2, patch.shape[1]), min(by + bh + 2, patch.shape[0])
        core = (labels[py0:py1, px0:px1] == k).astype(np.uint8)
        centre = self._weighted_centre(patch[py0:py1, px0:px1], core)
        if centre is None:
            return None, 'marker not seen'
        centre += (x0 + px0, y0 + py0)
        ratio = area / self.expected_area
        if ratio < self.MIN_AREA:
            return None, f'marker partly hidden ({100 * ratio:.0f}% of its area seen)'
        if ratio > 2.0:
            return None, f'marker blob too large ({ratio:.1f}x the bead)'
        return MarkerHit(centre, ratio), ''

    def _near_hint(self, small: np.ndarray, hint: np.ndarray, min_area: float
                   ) -> np.ndarray | None:
        """The bounding box (x, y, w, h) in ``small`` of the blob nearest ``hint`` that the
        whole-image search would pick, found in a window around the hint (the hue
        conversion and labelling of the whole image cost more than the rest of the frame's
        marker search); None when the window cannot tell (no blob in it, a blob cut by its
        edge, or the nearest blob further from the hint than the window's edge), and the
        whole image is searched."""
        hs, ws = small.shape[:2]
        r = int(max(16.0, 4.0 * self.diameter_px / self._factor))
        cx, cy = int(hint[0]), int(hint[1])
        x0, y0 = max(0, cx - r), max(0, cy - r)
        x1, y1 = min(ws, cx + r + 1), min(hs, cy + r + 1)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        count, _, stats, cents = cv2.connectedComponentsWithStats(
            self._mask(small[y0:y1, x0:x1]), connectivity=8)
        sw, sh = x1 - x0, y1 - y0
        best, best_d = None, np.inf
        for i in range(1, count):
            x, y, bw, bh, area = stats[i].tolist()
            if (x == 0 and x0 > 0) or (y == 0 and y0 > 0) or \
                    (x + bw == sw and x1 < ws) or (y + bh == sh and y1 < hs):
                return None             # cut by the window: its area and centre unknown
            if area >= min_area:
                d = float(np.linalg.norm(cents[i] + (x0, y0) - hint))
                if d < best_d:
                    best, best_d = i, d
        # a blob outside the window lies further from the hint than the window's edges
        edges = [hint[0] - x0 if x0 > 0 else np.inf, x1 - hint[0] if x1 < ws else np.inf,
                 hint[1] - y0 if y0 > 0 else np.inf, y1 - hint[1] if y1 < hs else np.inf]
        if best is None or best_d >= min(edges) - 1.0:
            return None
        return stats[best, :4] + (x0, y0, 0, 0)

    @staticmethod
    def _weighted_centre(patch: np.ndarray, core: np.ndarray) -> np.ndarray | None:
        """Centroid weighted by the marker's chroma, which is linear in pixel coverage.

        A pixel that mixes the bead with a grey surround (tube or background) has the
        bead's chroma scaled by the bead's share of the pixel, whatever the grey; so
        edge pixels count in proportion to how much bead they hold on every side.
        """
        f = patch.astype(np.float32)
        grey = f.mean(axis=2, keepdims=True)
        chroma = f - grey
        mean = chroma[core.astype(bool)].mean(axis=0)
        norm = float(np.linalg.norm(mean))
        if norm < 1e-3:
            return None
        weight = chroma @ (mean / norm)
        region = cv2.dilate(core, np.ones((3, 3), np.uint8), iterations=2).astype(bool)
        weight = np.where(region, np.clip(weight, 0.0, None), 0.0)
        total = float(weight.sum())
        if total <= 0:
            return None
        ys, xs = np.indices(weight.shape)
        return np.array([(weight * xs).sum() / total, (weight * ys).sum() / total])

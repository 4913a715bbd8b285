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

from scan_ros.tracking.calibration import PlaneCalibration, camera_pose_in_base

# hue of each marker colour [deg, 0-360]
MARKER_HUE_DEG = {'red': 0.0, 'orange': 30.0, 'yellow': 58.0, 'green': 125.0,
                  'cyan': 185.0, 'blue': 225.0, 'magenta': 300.0}
MARKER_COLORS = ('none', *MARKER_HUE_DEG)
# what the marker is, which says where its seen centre lies (see seen_centre_shift and
# dot_in_plane): a flat disc seen whole where it is (a sticker, as the simulated camera
# draws it), a dot painted on the tube's side facing the camera, a ball on the tube's axis
MARKER_SHAPES = ('flat', 'dot', 'bead')


@dataclass
class MarkerHit:
    centre_px: np.ndarray     # (2,) centroid in image pixels
    area_ratio: float         # seen area / expected area of the bead


def bead_seen_part(bead_radius_m: float, tube_radius_m: float, offset_m: float,
                   samples: int = 161) -> tuple[float, float]:
    """Where the seen part of a ball on the tube's axis has its centroid, and how much of
    it is seen: (shift along the tip axis from the ball's centre [m], seen share of its
    disc).

    The ball's centre lies ``offset_m`` past the tip on the axis (negative: behind it). Seen
    from the front, its outline is a disc of its radius around the centre's image; the tube
    ends at the tip and, behind it, hides the ball wherever the tube's surface lies nearer
    the camera than the ball's (always, for a ball no wider than the tube). So a ball
    sitting on the end shows a disc with a cap cut off on the tube's side, and its seen
    centroid lies past its centre: for a 3 mm ball 1 mm past the end of a 3.2 mm tube
    by 0.15 mm, which the tip would carry. Computed on a grid over the disc (orthographic
    view: the ball's centre is in the bending plane, so perspective moves its outline's
    centroid only by the square of the ball's size over the camera's distance).
    """
    rb, rt = float(bead_radius_m), float(tube_radius_m)
    u, v = np.meshgrid(np.linspace(-rb, rb, samples), np.linspace(-rb, rb, samples))
    disc = u * u + v * v <= rb * rb
    ball_front = np.sqrt(np.clip(rb * rb - u * u - v * v, 0.0, None))
    tube_front = np.sqrt(np.clip(rt * rt - v * v, 0.0, None))
    hidden = disc & (u < -offset_m) & (np.abs(v) < rt) & (tube_front > ball_front)
    seen = disc & ~hidden
    if not seen.any():
        return 0.0, 0.0
    return float(u[seen].mean()), float(np.count_nonzero(seen) / np.count_nonzero(disc))


def dot_in_plane(seen_xz: np.ndarray, tangent_xz: np.ndarray, camera_xyz: np.ndarray,
                 forward_xyz: np.ndarray, tube_radius_m: float) -> np.ndarray:
    """The axis point under a dot painted on the tube, from where its centre is seen.

    ``seen_xz`` is where the dot's centre maps into the bending plane (y = 0) through the
    calibration; but the dot lies on the tube's surface on the side facing the camera, a
    tube radius nearer to it than the axis (the renderer and a painter put it where the
    surface's normal, across the axis, points against the camera's optical axis
    ``forward_xyz``). Seen from ``camera_xyz`` it maps into the plane moved away from the
    camera's foot by about radius x (distance from the foot) / (camera's distance): 0.2 mm
    at 40 mm off the foot from 300 mm. The dot's centre is on the ray from the camera to
    ``seen_xz`` at the height the surface normal gives it; the axis point is that centre
    moved back by the radius along the normal.
    """
    t = np.array([tangent_xz[0], 0.0, tangent_xz[1]], float)
    t /= np.linalg.norm(t)
    look = -np.asarray(forward_xyz, float)
    n = look - (look @ t) * t
    n /= np.linalg.norm(n)
    q = np.array([seen_xz[0], 0.0, seen_xz[1]], float)
    c = np.asarray(camera_xyz, float)
    # the dot's centre q + lam (c - q) has y = radius * n_y
    lam = tube_radius_m * n[1] / c[1]
    centre = q + lam * (c - q)
    axis = centre - tube_radius_m * n
    return axis[[0, 2]]


def camera_pose_for_dot(cal: PlaneCalibration, distance_m: float = 0.0) -> np.ndarray | None:
    """The camera's pose in scan_base (4x4, :func:`camera_pose_in_base`) for placing a
    painted dot (:func:`dot_in_plane`), or None when it is not known.

    With the camera's intrinsics in the calibration (a checkerboard seen in three or more
    views) the pose follows from them. Without them one view of the plane does not tell
    how far away the camera is (a camera square to the plane looks the same from any
    distance at its own focal length), so the user's measured ``distance_m`` from the lens
    to the bending plane (0: not measured) fixes it: the focal length (square pixels, the
    principal point at the image centre, a webcam's usual) is the one whose pose from the
    homography lies that far from the plane.
    """
    if cal.camera_matrix is not None:
        return camera_pose_in_base(cal)
    if not distance_m > 0:
        return None
    cx, cy = 0.5 * (cal.width - 1), 0.5 * (cal.height - 1)
    f = distance_m * cal.px_per_m()
    pose = None
    for _ in range(8):
        k = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        pose = camera_pose_in_base(PlaneCalibration(cal.width, cal.height, cal.homography, k,
                                                    np.zeros(5)))
        d = abs(float(pose[1, 3]))
        if not d > 0:
            return None
        if abs(d - distance_m) < 1e-6:
            break
        f *= distance_m / d
    return pose


class MarkerFinder:
    """Hue/saturation/value thresholds for one marker colour and bead size."""

    MIN_AREA = 0.45     # seen share of the bead's area below which it counts as hidden
    # a blob with more than this share of its coverage outside the marker's disc around its
    # centre (1.5 px of blur added) is not the marker: whatever the marker is (a ball with
    # a cap hidden, a dot wrapped round the tube) its seen part lies inside that disc, and
    # a blob merged with something of its colour (a grid line of a cutting mat, a patch of
    # the mat between the tube and a line) does not
    MAX_OUTSIDE = 0.1

    def __init__(self, color: str, diameter_px: float, hue_tolerance_deg: float = 20.0,
                 min_saturation: int = 90, min_value: int = 60, seen_share: float = 1.0
                 ) -> None:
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
        self._min_saturation = float(min_saturation)
        self.diameter_px = float(diameter_px)
        # the area a whole marker shows (``seen_share`` of its disc: a ball on the tube's
        # end has a cap hidden behind the tube, see bead_seen_part)
        self.expected_area = np.pi * (diameter_px / 2.0) ** 2 * float(seen_share)
        self._factor = int(np.clip(diameter_px // 8, 1, 8))

    # a black level from this many grey levels on counts as lifted by veiling light
    LIFTED_BLACK = 16

    def veil(self, small: np.ndarray) -> tuple[int, float] | None:
        """The veiling light's grey and the least chroma of a marker pixel under it, or None
        when the frame shows none.

        Veiling light (haze, flare, a lamp shining into a lens without a hood, a camera's
        low-contrast setting) adds the same grey to every channel: a pixel's chroma
        (max - min) stays, its saturation (chroma / max) falls, at half the contrast a
        marker's from about 100 to 50 of 255. Its grey is the frame's black level (the
        darkest channel's 1st percentile, on every 4th pixel of the reduced frame); a
        pixel's saturation above it is its saturation without the veil. But a dark surface
        lifts the black level too, and above it a dim pixel of any tint is saturated: so a
        pixel also needs the chroma that ``min_saturation`` asks of the brightest pixels of
        the frame's range (its white level, the brightest channel's 99th percentile, less
        the black level), which the veil scales down with the marker's.
        """
        h, w = small.shape[:2]
        b, g, r = cv2.split(cv2.resize(small, (max(w // 4, 1), max(h // 4, 1)),
                                       interpolation=cv2.INTER_NEAREST))
        dark = cv2.min(cv2.min(b, g), r).ravel()
        k = len(dark) // 100
        black = int(np.partition(dark, k)[k])
        if black < self.LIFTED_BLACK:
            return None
        bright = cv2.max(cv2.max(b, g), r).ravel()
        white = int(np.partition(bright, len(bright) - 1 - k)[len(bright) - 1 - k])
        return black, self._min_saturation / 255.0 * max(white - black, 1)

    def _mask(self, bgr: np.ndarray, veil: tuple[int, float] | None = None) -> np.ndarray:
        """Marker pixels: hue in the marker's window, saturation and brightness over their
        limits; under a ``veil`` (:meth:`veil`) also those whose saturation above the
        veil's grey is over its limit and whose chroma is over the veil's least."""
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = None
        for lo, hi in self._ranges:
            m = cv2.inRange(hsv, lo, hi)
            mask = m if mask is None else cv2.bitwise_or(mask, m)
        if veil is None:
            return mask
        black, least_chroma = veil
        lifted = cv2.cvtColor(cv2.subtract(bgr, (float(black),) * 3 + (0.0,)),
                              cv2.COLOR_BGR2HSV)
        _, sat, val = cv2.split(hsv)
        # chroma = max - min = saturation x value / 255 (OpenCV's 8-bit HSV)
        strong = cv2.compare(cv2.multiply(sat, val, scale=1.0 / 255.0), least_chroma,
                             cv2.CMP_GE)
        for lo, hi in self._ranges:
            lo = lo.copy()
            lo[2] = max(lo[2] - black, 0.0)      # the brightness is still the pixel's own
            mask = cv2.bitwise_or(mask, cv2.bitwise_and(cv2.inRange(lifted, lo, hi), strong))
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
        return self._find(bgr, small, hint_px, self.veil(small))

    def _find(self, bgr: np.ndarray, small: np.ndarray, hint_px: np.ndarray | None,
              veil: tuple[int, float] | None) -> tuple[MarkerHit | None, str]:
        f = self._factor
        h, w = bgr.shape[:2]
        min_area = 0.2 * self.expected_area / (f * f)
        hint = None if hint_px is None else np.asarray(hint_px, float) / f
        box = None if hint is None else self._near_hint(small, hint, min_area, veil)
        if box is None:
            mask = self._mask(small, veil)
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
        roi = self._mask(patch, veil)
        n, labels, st, _ = cv2.connectedComponentsWithStats(roi, connectivity=8)
        if n < 2:
            return None, 'marker not seen'
        k = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
        # the centre is weighed over the blob dilated twice by 3x3: only its bounding box
        # grown by 2 pixels is read (the rest of the patch has no weight)
        bx, by, bw, bh = st[k, :4].tolist()
        px0, py0 = max(bx - 2, 0), max(by - 2, 0)
        px1, py1 = min(bx + bw + 2, patch.shape[1]), min(by + bh + 2, patch.shape[0])
        core = (labels[py0:py1, px0:px1] == k).astype(np.uint8)
        got = self._weighted_centre(patch[py0:py1, px0:px1], core, 0.5 * self.diameter_px)
        if got is None:
            return None, 'marker not seen'
        centre, outside, area = got
        centre += (x0 + px0, y0 + py0)
        ratio = area / self.expected_area
        if ratio < self.MIN_AREA:
            return None, f'marker partly hidden ({100 * ratio:.0f}% of its area seen)'
        if ratio > 2.0:
            return None, f'marker blob too large ({ratio:.1f}x the bead)'
        if outside > self.MAX_OUTSIDE:
            return None, (f'marker blob not round ({100 * outside:.0f} % of it outside the '
                          'marker\'s disc)')
        return MarkerHit(centre, ratio), ''

    def _near_hint(self, small: np.ndarray, hint: np.ndarray, min_area: float,
                   veil: tuple[int, float] | None = None) -> np.ndarray | None:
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
            self._mask(small[y0:y1, x0:x1], veil), connectivity=8)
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
    def _weighted_centre(patch: np.ndarray, core: np.ndarray, radius_px: float
                         ) -> tuple[np.ndarray, float, float] | None:
        """Centroid of the marker's outline, each pixel weighed by how much of it the
        marker covers.

        A pixel that mixes the marker with a grey surround (tube or background) has the
        marker's chroma scaled by the marker's share of the pixel, whatever the grey; but
        the marker's own chroma also scales with how brightly it is lit, and weighing
        pixels by their chroma leans the centre toward the light (0.1 - 0.2 mm across a
        shaded bead or a dot on the round tube). So the chroma of a pixel is compared with
        that of the whole marker pixels next to it: those inside the blob (with its holes,
        a highlight that washes the colour out, filled) count whole, those at its rim by
        their share of the local chroma. Returns the centre, the share of the coverage
        further than ``radius_px`` (and 1.5 px of blur) from it, and the coverage's sum (the
        marker's seen area in pixels, however far the thresholds reached into its blurred
        rim).
        """
        f = patch.astype(np.float32)
        grey = f.mean(axis=2, keepdims=True)
        chroma = f - grey
        mean = chroma[core.astype(bool)].mean(axis=0)
        norm = float(np.linalg.norm(mean))
        if norm < 1e-3:
            return None
        weight = np.clip(chroma @ (mean / norm), 0.0, None)
        filled = core.copy()
        outline, _ = cv2.findContours(core, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(filled, outline, -1, 1, -1)
        inner = cv2.erode(filled, np.ones((3, 3), np.uint8)).astype(bool)
        # the chroma of whole marker pixels near each pixel (mean over a 7x7 window)
        near = cv2.blur(np.where(inner, weight, 0.0).astype(np.float32), (7, 7))
        share = cv2.blur(inner.astype(np.float32), (7, 7))
        full = np.where(share > 0, near / np.maximum(share, 1e-6), 0.0)
        region = cv2.dilate(filled, np.ones((3, 3), np.uint8), iterations=2).astype(bool)
        cover = np.where(full > 0, np.clip(weight / np.maximum(full, 1e-6), 0.0, 1.0), 0.0)
        cover = np.where(inner, 1.0, np.where(region, cover, 0.0))
        total = float(cover.sum())
        if total <= 0:
            return None
        ys, xs = np.indices(cover.shape)
        centre = np.array([(cover * xs).sum() / total, (cover * ys).sum() / total])
        far = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 > (radius_px + 1.5) ** 2
        return centre, float(cover[far].sum() / total), total

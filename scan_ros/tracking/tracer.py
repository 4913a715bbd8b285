"""Follow the manipulator's silhouette from its base to its distal end, in pixels.

Instead of segmenting and skeletonising the whole image, the tracer walks along the tube:
from the known base point and direction it predicts the next centreline point one step
ahead (keeping the current curvature), samples an intensity profile across the tube there
(a short strip of parallel lines, averaged), finds the tube's two edges at half contrast
between the local background and tube levels (sub-pixel), and moves to the midpoint.
Only a few thousand pixels are read per frame, so the cost does not grow with resolution,
the local levels follow lighting changes, and the walk keeps going round bends of any
angle (past 180 degrees the tip points back at the base). Where the tube is hidden the
walk coasts along the predicted arc for up to ``max_gap_px`` and picks the tube up again
behind the occluder. At the end, the distal end face is located on three lines along the
axis; the caller checks they lie on a face square to the axis in the plane (a skewed
edge is an occluder, not the end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass
class TraceParams:
    """Pixel-space settings, derived from the metric configuration and the calibration."""

    step_px: float
    diameter_px: float
    max_gap_px: float
    max_length_px: float
    end_zone_px: float = np.inf           # past this walked length a lost tube is its end
    min_contrast: float = 20.0
    dark: bool = True                     # tube darker than the background
    exclusion_px: np.ndarray | None = None  # polygon (k, 2) the walk must not enter (base)


@dataclass
class Trace:
    """Result of one walk, in (distorted) image pixels."""

    points_px: np.ndarray                 # (k, 2) centreline from the base point on
    measured: np.ndarray                  # (k,) True where the tube was seen (False: bridged)
    end_px: np.ndarray | None = None      # the distal end face's centre, when found square
    end_direction: np.ndarray | None = None  # unit axis direction at the end
    end_lines_px: np.ndarray | None = None   # (3, 2) end-face crossings of three axial lines
    stop: str = ''                        # why the walk stopped
    end_problem: str = ''                 # why no end was found
    levels: tuple[float, float] = (0.0, 0.0)  # background and tube grey levels
    widths_px: list[float] = field(default_factory=list)


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class Tracer:
    """Walks the tube in a grey image. Reusable across frames (holds no per-frame state)."""

    LINES = 5                                            # parallel lines per cross profile
    MAX_TURN_CHANGE = 0.35                               # rad per step: sharper is not the tube

    def __init__(self, params: TraceParams) -> None:
        self.p = params
        d = params.diameter_px
        self._half = 1.5 * d + 3.0                       # half length of a cross profile
        spacing = 0.5 if d < 16 else min(1.5, d / 32.0)
        n = int(min(128, max(24, np.ceil(2 * self._half / spacing))))
        s = np.linspace(-self._half, self._half, n).astype(np.float32)
        self._ds = float(s[1] - s[0])
        a = 0.3 * min(params.step_px, d)
        o = np.linspace(-a, a, self.LINES).astype(np.float32)
        # (LINES, n, 2) sample offsets (across, along); rotated into the image per profile
        grid = np.stack(np.broadcast_arrays(s[None, :], o[:, None]), axis=-1)
        self._grid = np.ascontiguousarray(grid, dtype=np.float32)
        self._n = n
        self._q = max(2, n // 6)
        centre = np.flatnonzero(np.abs(s) < 0.9 * d)
        self._c0, self._c1 = int(centre[0]), int(centre[-1]) + 1
        self._c80 = int(0.8 * (self._c1 - self._c0 - 1))
        self._merge = 0.3 * d / self._ds + 1.0
        self._reach = 0.6 * d / self._ds
        self._sign = -1.0 if params.dark else 1.0
        self._min_contrast = params.min_contrast * self.LINES

    # --- profiles -----------------------------------------------------------------------
    def _sample(self, gray: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        v = cv2.remap(gray, xs.astype(np.float32), ys.astype(np.float32), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        return -v if self.p.dark else v

    def cross_profile(self, gray: np.ndarray, cx: float, cy: float, dx: float, dy: float):
        """Tube centre offset across (dx, dy) at (cx, cy): (offset_px, width_px, bg, fg).

        None when no tube of about the right width stands out there. Grey levels are
        returned as sums over the profile's lines (sign-flipped for a dark tube).
        """
        rot = np.array([[-dy, dx], [dx, dy]], np.float32)
        coords = self._grid @ rot
        coords += np.array([cx, cy], np.float32)
        raw = cv2.remap(gray, coords, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        v = np.add.reduce(raw, axis=0, dtype=np.float32)
        if self._sign < 0:
            v = -v
        q = self._q
        # background: the lighter side (for a dark tube), so that something dark on one
        # side (an occluder, the other cable) does not lower the threshold
        h = q // 2
        bg = min(float(np.partition(v[:q], h)[h]), float(np.partition(v[-q:], h)[h]))
        fg = float(np.partition(v[self._c0:self._c1], self._c80)[self._c80])
        contrast = fg - bg
        if contrast < self._min_contrast:
            return None
        thr = bg + 0.5 * contrast
        idx = np.flatnonzero(v > thr)
        if len(idx) == 0:
            return None
        mid = (self._n - 1) * 0.5
        k = int(np.argmin(np.abs(idx - mid)))
        if abs(idx[k] - mid) > self._reach:
            return None
        # the run around idx[k], bridging short gaps (a highlight, a notch)
        breaks = np.flatnonzero(np.diff(idx) > self._merge)
        j = int(np.searchsorted(breaks, k))
        s0 = int(idx[breaks[j - 1] + 1]) if j > 0 else int(idx[0])
        e0 = int(idx[breaks[j]]) if j < len(breaks) else int(idx[-1])
        if s0 == 0 or e0 == self._n - 1:
            return None
        vs0, vs1, ve0, ve1 = float(v[s0 - 1]), float(v[s0]), float(v[e0]), float(v[e0 + 1])
        left = s0 - 1 + (thr - vs0) / (vs1 - vs0)
        right = e0 + (ve0 - thr) / (ve0 - ve1)
        width = (right - left) * self._ds
        dpx = self.p.diameter_px
        if not 0.6 * dpx <= width <= 1.5 * dpx:
            return None
        offset = (left + right) * 0.5 * self._ds - self._half
        return offset, width, bg / self.LINES, fg / self.LINES

    # --- the walk -----------------------------------------------------------------------
    def trace(self, gray: np.ndarray, start_px: np.ndarray, direction: np.ndarray) -> Trace:
        """Walk from ``start_px`` (the base point) along ``direction`` to the distal end."""
        p = self.p
        h, w = gray.shape[:2]
        m = self._half
        xmax, ymax = w - 1 - m, h - 1 - m
        poly = p.exclusion_px
        step_px = p.step_px
        px, py = float(start_px[0]), float(start_px[1])
        norm = math.hypot(float(direction[0]), float(direction[1]))
        dx, dy = float(direction[0]) / norm, float(direction[1]) / norm
        pts, measured, widths = [(px, py)], [True], []
        bgs, fgs = [], []
        turn, gap, length, last_good = 0.0, 0.0, 0.0, 0
        good_turn, good_dir = 0.0, (dx, dy)
        stop = 'gap'
        while True:
            if length > p.max_length_px:
                stop = 'too long'
                break
            ct, st = math.cos(turn), math.sin(turn)
            ex, ey = ct * dx - st * dy, st * dx + ct * dy
            cx, cy = px + step_px * ex, py + step_px * ey
            if not (m <= cx <= xmax and m <= cy <= ymax):
                # coasting past the end near the border is a normal end of the walk
                stop = 'left image' if gap == 0 else 'gap'
                break
            hit = None
            if poly is None or cv2.pointPolygonTest(poly, (cx, cy), False) < 0:
                hit = self.cross_profile(gray, cx, cy, ex, ey)
            if hit is not None and len(widths) >= 3:
                # the tube keeps its width: a much narrower or wider profile is the end
                # face cut by the strip, a partial occlusion or something else
                usual = sorted(widths[-5:])[len(widths[-5:]) // 2]
                if abs(hit[1] - usual) > 0.15 * usual:
                    hit = None
            if hit is not None:
                offset, width, bg, fg = hit
                mx, my = cx - offset * ey, cy + offset * ex
                sx, sy = mx - px, my - py
                sn = math.hypot(sx, sy)
                if gap > 0:
                    # first point behind a hidden stretch: the step from the last coasted
                    # point is skewed, so keep the coasting direction and curvature
                    nx, ny, measured_turn = ex, ey, turn
                else:
                    nx, ny = sx / sn, sy / sn
                    measured_turn = math.atan2(dx * ny - dy * nx, dx * nx + dy * ny)
                    if abs(measured_turn - turn) > self.MAX_TURN_CHANGE:
                        hit = None
            if hit is not None:
                cx, cy = mx, my
                turn = 0.5 * turn + 0.5 * measured_turn
                dx, dy, gap = nx, ny, 0.0
                widths.append(width)
                bgs.append(bg)
                fgs.append(fg)
                measured.append(True)
                last_good = len(pts)
                good_turn, good_dir = turn, (dx, dy)
                length += sn
            else:
                gap += step_px
                if gap > p.max_gap_px or length >= p.end_zone_px:
                    break
                dx, dy = ex, ey
                measured.append(False)
                length += step_px
            px, py = cx, cy
            pts.append((px, py))
        pts_a = np.array(pts[:last_good + 1])
        meas_a = np.array(measured[:last_good + 1])
        levels = (float(np.median(bgs)), float(np.median(fgs))) if bgs else (0.0, 0.0)
        out = Trace(pts_a, meas_a, stop=stop, levels=levels, widths_px=widths)
        if stop == 'gap' and bgs:
            self._find_end(gray, out, np.array(good_dir), good_turn)
        elif stop != 'gap':
            out.end_problem = stop
        else:
            out.end_problem = 'no tube at the base point'
        return out

    # --- the distal end -----------------------------------------------------------------
    def _find_end(self, gray: np.ndarray, tr: Trace, d: np.ndarray, turn: float) -> None:
        p = self.p
        start = tr.points_px[-1]
        kappa = turn / p.step_px
        t = np.arange(-0.5 * p.step_px, p.step_px + 1.5 * p.diameter_px, 0.5)
        if abs(kappa) > 1e-9:
            along, side = np.sin(kappa * t) / kappa, (1 - np.cos(kappa * t)) / kappa
        else:
            along, side = t, np.zeros_like(t)
        n = np.array([-d[1], d[0]])
        cx = start[0] + along * d[0] + side * n[0]
        cy = start[1] + along * d[1] + side * n[1]
        # local normal turns with the arc
        nx = n[0] * np.cos(kappa * t) - d[0] * np.sin(kappa * t)
        ny = n[1] * np.cos(kappa * t) - d[1] * np.sin(kappa * t)
        offs = np.array([-0.3, 0.0, 0.3]) * p.diameter_px
        xs = cx[None, :] + offs[:, None] * nx[None, :]
        ys = cy[None, :] + offs[:, None] * ny[None, :]
        v = self._sample(gray, xs, ys)
        bg, fg = tr.levels
        thr = bg + 0.5 * (fg - bg)
        i0 = int(np.searchsorted(t, 0.0))
        clear = int(np.ceil(0.75 * p.diameter_px / 0.5))   # background for 0.75 D beyond the end
        ends = []
        for row in v:
            below = np.flatnonzero(row[i0:] < thr)
            if len(below) == 0:
                tr.end_problem = 'tube runs on past the search window'
                return
            j = i0 + int(below[0])
            if np.any(row[j:j + clear] > thr):
                # the tube does not end cleanly here (occluder edge, clutter beyond)
                tr.end_problem = 'no clean end after the last tube point'
                return
            ends.append(t[j - 1] + (row[j - 1] - thr) / (row[j - 1] - row[j]) * (t[j] - t[j - 1]))
        ends = np.array(ends)
        ka = kappa * ends
        safe = np.where(np.abs(ka) > 1e-9, ka, 1.0)
        along = np.where(np.abs(ka) > 1e-9, np.sin(ka) / safe * ends, ends)
        side = np.where(np.abs(ka) > 1e-9, (1 - np.cos(ka)) / safe * ends, 0.0)
        centres = start[None, :] + along[:, None] * d[None, :] + side[:, None] * n[None, :]
        normals = (np.cos(ka)[:, None] * n[None, :] - np.sin(ka)[:, None] * d[None, :])
        # where each line crosses the end face; square in the plane is checked by the caller
        tr.end_lines_px = centres + offs[:, None] * normals
        tr.end_px = centres[1]
        tr.end_direction = _rot(d, float(ka[1]))

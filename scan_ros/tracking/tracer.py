"""Follow the manipulator's silhouette from its base to its distal end, in pixels.

Instead of segmenting and skeletonising the whole image, the tracer walks along the tube:
from the known base point and direction it predicts the next centreline point one step
ahead (keeping the current curvature), reads a cross profile there and finds the tube's
two edges in it (:mod:`.profiles`: colour steps, either polarity), and moves to their
midpoint. Only a few thousand pixels are read per frame, so the cost does not grow with
resolution, and the walk keeps going round bends of any angle (past 180 degrees the tip
points back at the base).

A profile is taken only if it continues the tube: of the tube's width, its centre near the
prediction and its inside the tube's colour (a crossing cable, a ruler or the shadow does
not divert the walk). When the pair fails, one edge of the expected kind and the known
width may place the tube, or its look across it (correlation with the last profiles);
where nothing does, the walk coasts along the predicted arc for up to ``max_gap_px`` and
picks the tube up again behind the occluder. Profiles may be cut by the image border as
long as the tube's edges are inside.

At the end, the walk's last point is moved onto the axis by two fresh profiles behind it,
and the distal end face is located on five lines along the axis, each compared with two
lines just beside the tube (what lies beside it right there): the end is where a line
stops differing from both for good; shorter breaks (a see-through notch, a painted dot)
are part of the tube. The caller fits the end face to the five crossings (seen in
perspective, square to the axis; a skewed edge is an occluder, not the end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from scan_ros.tracking.profiles import CrossProfiler, ProfileHit, _dist2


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


@dataclass
class Trace:
    """Result of one walk, in (distorted) image pixels."""

    points_px: np.ndarray                 # (k, 2) centreline from the base point on
    measured: np.ndarray                  # (k,) True where the tube was seen (False: bridged)
    end_px: np.ndarray | None = None      # the distal end face's centre, when found square
    end_direction: np.ndarray | None = None  # unit axis direction at the end
    end_lines_px: np.ndarray | None = None   # (k, 2) end-face crossings of k axial lines
    end_offsets_px: np.ndarray | None = None  # (k,) those lines' offsets from the axis
    stop: str = ''                        # why the walk stopped
    end_problem: str = ''                 # why no end was found
    widths_px: list[float] = field(default_factory=list)
    contrasts: list[float] = field(default_factory=list)   # weaker edge step per profile
    tube_colour: np.ndarray | None = None  # median inside colour
    sides: tuple[np.ndarray, np.ndarray] | None = None     # running outside colours
    tube_across: np.ndarray | None = None  # (k, C) the tube's colour under each end line
    end_contrast: float = 0.0             # tube to background step at the end face
    single_edge: int = 0                  # profiles placed by one edge and the width


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class Tracer:
    """Walks the tube in an image. Reusable across frames (holds no per-frame state)."""

    MAX_TURN_CHANGE = 0.35                               # rad per step: sharper is not the tube
    END_LINES = (-0.4, -0.2, 0.0, 0.2, 0.4)              # axial lines at the end [diameters]
    OUTSIDE = 0.75                                       # ... and beside it, on background
    COLOUR_RATE = 0.3                                    # weight of a new profile's colours

    def __init__(self, params: TraceParams) -> None:
        self.p = params
        self.profiler = CrossProfiler(params.diameter_px, params.step_px, params.min_contrast,
                                      params.polarity, self.END_LINES)

    # --- the walk -----------------------------------------------------------------------
    def trace(self, image: np.ndarray, start_px: np.ndarray, direction: np.ndarray,
              find_end: bool = True) -> Trace:
        """Walk from ``start_px`` (the base point) along ``direction`` to the distal end
        (and find the end face, unless ``find_end`` is false: a marker gives the tip)."""
        p = self.p
        prof = self.profiler
        h, w = image.shape[:2]
        poly = p.exclusion_px
        base_x, base_y = float(start_px[0]), float(start_px[1])
        # the base region can only matter this close to the base point
        poly_reach = 0.0 if poly is None else float(
            np.max(np.hypot(poly[..., 0] - base_x, poly[..., 1] - base_y)))
        step_px = p.step_px
        dpx = p.diameter_px
        px, py = float(start_px[0]), float(start_px[1])
        norm = math.hypot(float(direction[0]), float(direction[1]))
        dx, dy = float(direction[0]) / norm, float(direction[1]) / norm
        pts, measured, widths, contrasts = [(px, py)], [True], [], []
        colours = None                  # running inside / left / right colours (3, C)
        single = 0                      # profiles placed by one edge or by their look
        template = None                 # the tube's look across it (CrossProfiler.match)
        tube_contrast = 0.0
        turn, gap, length, last_good = 0.0, 0.0, 0.0, 0
        good_turn, good_dir = 0.0, (dx, dy)
        stop = 'gap'
        # the profile's centre must be inside the image; the profile itself may be cut by
        # the border as long as the tube's edges are in (see CrossProfiler.sample)
        margin = 1.0
        while True:
            if length > p.max_length_px:
                stop = 'too long'
                break
            ct, st = math.cos(turn), math.sin(turn)
            ex, ey = ct * dx - st * dy, st * dx + ct * dy
            cx, cy = px + step_px * ex, py + step_px * ey
            if not (margin <= cx <= w - 1 - margin and margin <= cy <= h - 1 - margin):
                # coasting past the end near the border is a normal end of the walk
                stop = 'left image' if gap == 0 else 'gap'
                break
            hit = None
            if poly is None or math.hypot(cx - base_x, cy - base_y) > poly_reach or \
                    cv2.pointPolygonTest(poly, (cx, cy), False) < 0:
                v, k0, k1 = prof.sample(image, cx, cy, ex, ey)
                usual = sorted(widths[-5:])[(min(len(widths), 5) - 1) // 2] if widths else None
                # walking, the prediction is good to a fraction of a diameter; behind a
                # hidden stretch it may be off by more
                hit = prof.locate(v, k0, k1, 0.0, usual, 0.3 + 0.15 * gap / dpx,
                                  colours if len(widths) >= 3 else None)
                if hit is not None and len(widths) >= 3:
                    # the tube keeps its width: a much narrower or wider profile is the end
                    # face cut by the strip, a partial occlusion or something else
                    if abs(hit.width_px - usual) > 0.1 * usual:
                        hit = None
                painted = False
                if hit is not None and colours is not None:
                    hit, painted = self._same_tube(hit, colours, tube_contrast, usual,
                                                   p.min_contrast)
                matched = False
                if hit is None and template is not None and usual is not None:
                    found = prof.match(v, k0, k1, template, 0.0, 0.3 + 0.15 * gap / dpx)
                    if found is not None:
                        hit = ProfileHit(found[0], usual, 0.0, colours, edges=0)
                        matched = True
            if hit is not None:
                offset = hit.offset_px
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
                if hit.edges == 2:
                    widths.append(hit.width_px)
                    look = prof.template(v, hit)
                    if look is not None:
                        template = look if template is None or len(look) != len(template) \
                            else template + self.COLOUR_RATE * (look - template)
                else:
                    single += 1
                if not matched:
                    contrasts.append(hit.contrast)
                if colours is None:
                    colours = hit.colours
                elif not painted and not matched:
                    # running colours (exponential mean over the last few profiles)
                    colours = colours + self.COLOUR_RATE * (hit.colours - colours)
                inside, left, right = colours[:3].tolist()
                tube_contrast = math.sqrt(max(_dist2(left, inside), _dist2(right, inside)))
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
        out = Trace(pts_a, meas_a, stop=stop, widths_px=widths, contrasts=contrasts,
                    single_edge=single)
        if colours is not None:
            out.tube_colour, out.sides = colours[0], (colours[1], colours[2])
            out.tube_across = colours[3:]
        if stop == 'gap' and colours is not None:
            if find_end:
                self._find_end(image, out, np.array(good_dir), good_turn)
        elif stop != 'gap':
            out.end_problem = stop
        else:
            out.end_problem = 'no tube at the base point'
        return out

    @staticmethod
    def _same_tube(hit, colours: np.ndarray, contrast: float, usual: float | None,
                   floor: float):
        """(hit or None, painted): is the profile the tube seen so far?

        The tube's colour drifts slowly along it (shading, vignetting); something else in
        the strip (a cable across, a shadow, the ruler) differs by a good part of the
        tube-to-background contrast. A profile whose inside alone differs, between the
        tube's own two edges at its exact width with the background on both sides as
        before, is the tube with something painted on it (a marker dot): it is taken, but
        its colour does not change the tube's.
        """
        # shading along a curling tube changes its colour by some tens of grey levels
        contrast = max(contrast, 2.5 * floor)
        limit = 0.25 * contrast * contrast
        d2 = [_dist2(a, b) for a, b in zip(hit.colours[:3].tolist(), colours[:3].tolist(),
                                             strict=True)]
        if d2[0] <= limit:
            return hit, False
        if usual is not None and abs(hit.width_px - usual) <= 0.05 * usual \
                and d2[1] <= 0.25 * limit and d2[2] <= 0.25 * limit:
            return hit, True
        return None, False

    # --- the distal end -----------------------------------------------------------------
    def _find_end(self, image: np.ndarray, tr: Trace, d: np.ndarray, turn: float) -> None:
        """Locate the end face on axial lines across the tube's end (see the module docs).

        Two more lines run outside the tube, 0.75 diameters from its axis: they see the
        background beside the tube at every point along the axis, so each inner line is
        compared with what is beside it right there (a table that changes colour, a shadow
        on one side, texture), not with colours remembered from further down the tube.
        A sample is the tube's (or a dot's or highlight's on it) while it differs from both
        outside lines by at least half as much as the line does on the tube; the end is
        where it stops doing so for good (0.75 diameters, or to the image border if that
        comes first); shorter breaks are see-through notches or something across it.
        """
        p = self.p
        start = tr.points_px[-1]
        kappa = turn / p.step_px
        start, d = self._recentre(image, tr, start, d, kappa)
        res = 0.5 if p.diameter_px < 24 else p.diameter_px / 48.0     # sample spacing [px]
        # from behind the last tube point (its strip reaches half its length past the end)
        behind = p.step_px + 2.0 * self.profiler.along_half
        t = np.arange(-behind, p.step_px + 1.5 * p.diameter_px, res)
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
        offs = np.asarray(self.END_LINES) * p.diameter_px
        lines = np.concatenate([[-self.OUTSIDE], self.END_LINES, [self.OUTSIDE]]) * p.diameter_px
        xs = (cx[None, :] + lines[:, None] * nx[None, :]).astype(np.float32)
        ys = (cy[None, :] + lines[:, None] * ny[None, :]).astype(np.float32)
        hgt, wid = image.shape[:2]
        inside = (xs >= 0) & (xs <= wid - 1) & (ys >= 0) & (ys <= hgt - 1)
        v = cv2.remap(image, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        v = v.astype(np.float32)
        if v.ndim == 2:
            v = v[:, :, None]
        # smooth along the axis a little (noise, texture): a box of about 1.5 px
        k = max(1, int(round(1.5 / res)))
        if k > 1:
            v = cv2.blur(v, (k, 1), borderType=cv2.BORDER_REPLICATE)
        left, right = v[0], v[-1]
        clear = int(np.ceil(0.75 * p.diameter_px / res))   # background for 0.75 D beyond
        least_clear = int(np.ceil(0.25 * p.diameter_px / res))  # ... or this, at the border
        longest_gap = int(np.ceil(1.0 * p.diameter_px / res))
        first = int(np.ceil((behind + p.step_px) / res))   # the tube must show up by then
        floor = p.min_contrast * math.sqrt(v.shape[2])
        ends, levels = [], []
        for row, ok in zip(v[1:-1], inside[1:-1] & inside[0] & inside[-1], strict=True):
            end = self._end_on_line(row, ok, left, right, first, clear, least_clear,
                                    longest_gap, floor)
            if isinstance(end, str):
                tr.end_problem = end
                return
            j, level = end
            ends.append(t[0] + j * res)
            levels.append(level / math.sqrt(v.shape[2]))
        ends = np.array(ends)
        tr.end_contrast = float(min(levels))
        ka = kappa * ends
        safe = np.where(np.abs(ka) > 1e-9, ka, 1.0)
        along = np.where(np.abs(ka) > 1e-9, np.sin(ka) / safe * ends, ends)
        side = np.where(np.abs(ka) > 1e-9, (1 - np.cos(ka)) / safe * ends, 0.0)
        centres = start[None, :] + along[:, None] * d[None, :] + side[:, None] * n[None, :]
        normals = (np.cos(ka)[:, None] * n[None, :] - np.sin(ka)[:, None] * d[None, :])
        # where each line crosses the end face; the caller fits the face to them in the plane
        mid = len(offs) // 2
        tr.end_lines_px = centres + offs[:, None] * normals
        tr.end_offsets_px = offs
        tr.end_px = centres[mid]
        tr.end_direction = _rot(d, float(ka[mid]))

    def _recentre(self, image: np.ndarray, tr: Trace, start: np.ndarray, d: np.ndarray,
                  kappa: float) -> tuple[np.ndarray, np.ndarray]:
        """The walk's last point moved onto the axis by two fresh profiles behind it.

        The last walk points may be off the axis (one edge only, something beside the
        tube): the end's lines must run on the tube. Two profiles half a diameter and one
        diameter back along the arc, both finding a pair of the tube's width, say where
        the axis is across; otherwise the walk's own point stays.
        """
        prof, dpx = self.profiler, self.p.diameter_px
        usual = float(np.median(tr.widths_px[-5:])) if tr.widths_px else dpx
        centres = []
        n = np.array([-d[1], d[0]])
        for back in (0.5 * dpx, 1.0 * dpx):
            # the point ``back`` before the last one on the walk's arc, and its direction
            if abs(kappa) > 1e-9:
                along, side = -np.sin(kappa * back) / kappa, (1 - np.cos(kappa * back)) / kappa
            else:
                along, side = -back, 0.0
            c = start + along * d + side * n
            direction = _rot(d, -kappa * back)
            v, k0, k1 = prof.sample(image, float(c[0]), float(c[1]), float(direction[0]),
                                    float(direction[1]))
            hit = prof.locate(v, k0, k1, 0.0, usual, 0.4)
            if hit is None or abs(hit.width_px - usual) > 0.1 * usual:
                return start, d
            nrm = np.array([-direction[1], direction[0]])
            centres.append(c + hit.offset_px * nrm)
        # the walk's direction is the steadier (smoothed over many steps); its point is
        # moved across to where the two profiles put the axis, on average
        shift = 0.5 * float((centres[0] - self._on_arc(start, d, kappa, -0.5 * dpx)) @ n
                            + (centres[1] - self._on_arc(start, d, kappa, -1.0 * dpx)) @ n)
        return start + shift * n, d

    @staticmethod
    def _on_arc(start: np.ndarray, d: np.ndarray, kappa: float, s: float) -> np.ndarray:
        """The point ``s`` along the arc through ``start`` with direction ``d``."""
        n = np.array([-d[1], d[0]])
        if abs(kappa) > 1e-9:
            return start + np.sin(kappa * s) / kappa * d + (1 - np.cos(kappa * s)) / kappa * n
        return start + s * d

    @staticmethod
    def _end_on_line(row: np.ndarray, ok: np.ndarray, left: np.ndarray, right: np.ndarray,
                     first: int, clear: int, least_clear: int, longest_gap: int,
                     floor: float) -> tuple[float, float] | str:
        """(sub-sample index of the end, the line's contrast on the tube) or the problem."""
        diff = np.minimum(np.linalg.norm(row - left, axis=1),
                          np.linalg.norm(row - right, axis=1))
        # how much the line differs from the background on the tube: behind the last tube
        # point (the very first samples), where it surely is the tube
        head = np.sort(diff[:max(3, first // 2)])
        level = float(head[int(0.75 * (len(head) - 1))])
        if level < floor:
            return 'the tube does not reach its last point'
        thr = 0.5 * level
        on = diff >= thr
        seen = np.flatnonzero(on[:first])
        if len(seen) == 0:
            return 'the tube does not reach its last point'
        n = len(row)
        j, gap = int(seen[0]) + 1, 0
        while True:
            if j >= n:
                return 'tube runs on past the search window'
            if not ok[j]:
                return 'tip at the image border'
            if not on[j]:
                visible = int(np.count_nonzero(ok[j:j + clear]))
                if visible < clear and visible < least_clear:
                    return 'tip at the image border'
                if visible < clear and j + visible >= n:
                    return 'tube runs on past the search window'
                if np.count_nonzero(on[j:j + visible]) <= 0.1 * visible:
                    break
                gap += 1
                if gap > longest_gap:
                    return 'no clean end after the last tube point'
            else:
                gap = 0
            j += 1
        a = j - 1
        fa, fb = float(diff[a]) - thr, float(diff[j]) - thr
        frac = 0.5 if fa <= fb else min(max(fa / (fa - fb), 0.0), 1.0)
        return a + frac, level

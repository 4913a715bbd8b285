"""A second walk along the tube that keeps the width the tube is seen to have.

The tracker's first walk (:mod:`.tracer`) takes the tube's width from the calibration at
every step. Where that fails (a tube whose edges the box filter sees inside its outline,
with a strong highlight along it and a cable behind it: the pairs at the calibrated width
are the wrong ones), this walk, the tracker's earlier one, often still follows the tube:
its first profile takes the pair nearest the prediction within 0.7-1.4 diameters, and from
then on the tube must keep the width it had over the last five profiles (within 10 %) and
its colour (inside, both sides); one edge of the expected kind and that width, or the
tube's look across it (:meth:`~.seen_width_profiles.CrossProfiler.match`), bridge a profile
where the pair fails; where nothing does, the walk coasts along the predicted arc for up to
``max_gap_px``. It returns the same :class:`~.tracer.Trace` as the first walk, so the
tracker fits and checks its points the same way. Nothing here imports rclpy.
"""

from __future__ import annotations

import math

import numpy as np

from scan_ros.tracking.profiles import BAND, NONE, PAIR, SINGLE
from scan_ros.tracking.seen_width_profiles import CrossProfiler, ProfileHit, _dist2
from scan_ros.tracking.tracer import BaseRegion, Trace, TraceParams, ahead


class SeenWidthTracer:
    """Walks the tube keeping its seen width. Reusable across frames (no per-frame state)."""

    MAX_TURN_CHANGE = 0.35                               # rad per step: sharper is not the tube
    COLOUR_RATE = 0.3                                    # weight of a new profile's colours

    def __init__(self, params: TraceParams) -> None:
        self.p = params
        self.profiler = CrossProfiler(params.diameter_px, params.step_px, params.min_contrast,
                                      params.polarity)

    def trace(self, image: np.ndarray, start_px: np.ndarray, direction: np.ndarray) -> Trace:
        """Walk from ``start_px`` (the base point) along ``direction`` until the tube ends."""
        p = self.p
        prof = self.profiler
        h, w = image.shape[:2]
        base = BaseRegion(p.exclusion_px, start_px)
        step_px = p.step_px
        dpx = p.diameter_px
        px, py = float(start_px[0]), float(start_px[1])
        norm = math.hypot(float(direction[0]), float(direction[1]))
        dx, dy = float(direction[0]) / norm, float(direction[1]) / norm
        pts, measured, kinds, widths, contrasts = [(px, py)], [True], [PAIR], [], []
        colours = None                  # running inside / left / right colours (3, C)
        template = None                 # the tube's look across it (CrossProfiler.match)
        tube_contrast = 0.0
        turn, gap, length, last_good = 0.0, 0.0, 0.0, 0
        stop = 'gap'
        # the profile's centre must be inside the image; the profile itself may be cut by
        # the border as long as the tube's edges are in (see CrossProfiler.sample)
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
                kinds.append(BAND if matched else (PAIR if hit.edges == 2 else SINGLE))
                last_good = len(pts)
                length += sn
            else:
                gap += step_px
                if gap > p.max_gap_px or length >= p.end_zone_px:
                    break
                dx, dy = ex, ey
                measured.append(False)
                kinds.append(NONE)
                length += step_px
            px, py = cx, cy
            pts.append((px, py))
        keep = last_good + 1
        usual = float(np.median(widths)) if widths else p.diameter_px
        # the width is the walk's own: its steadiness is measured against its median
        return Trace(np.array(pts[:keep]), np.array(measured[:keep]), np.array(kinds[:keep]),
                     stop=stop, widths_px=widths, expected_px=[usual] * len(widths),
                     contrasts=contrasts)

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


"""Where the tube ends along its fitted axis, to check the tip the known length gives.

The tip comes from the fitted centreline at the manipulator's length; the end face only
has to confirm it: the tube must be seen right up to there and must stop there (a tube
running on is another object or a wrong curve, a tube stopping short has its tip hidden).
Three lines run along the fitted axis over the last millimetres and past the tip (at 0 and
+-0.3 diameters), and two more beside the tube (at +-0.75 diameters: what lies beside it
right there, a table that changes colour, a shadow, texture). A sample of an inner line is
the tube's while it differs from both outside lines by at least half as much as that line
does on the tube; the tube ends where all three lines stop doing so for good (a clear
stretch of 0.5 diameters after it, or up to the image border if that comes first); shorter
breaks are see-through notches or paint. Nothing here imports rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scan_ros.tracking.calibration import PlaneCalibration
from scan_ros.tracking.centreline import Centreline
from scan_ros.tracking.stats import median, percentile

INNER = (-0.3, 0.0, 0.3)       # axial lines on the tube [diameters from the axis]
OUTER = 0.75                   # ... and beside it


@dataclass
class EndCheck:
    """What the axial lines saw at the tip."""

    end_m: float | None           # arc length where the tube ends (None: not found)
    contrast: float               # the lines' contrast on the tube [grey levels]
    problem: str = ''             # why it does not confirm the tip ('' if it does)
    line_ends_m: tuple = ()       # arc length where each inner line (INNER) saw it end


def check_end(image: np.ndarray, cal: PlaneCalibration, curve: Centreline, diameter_m: float,
              before_m: float, after_m: float, tolerance_m: float, min_contrast: float,
              spacing_px: float = 0.5) -> EndCheck:
    """Find the tube's end between ``before_m`` before the tip and ``after_m`` past it, and
    say whether it is within ``tolerance_m`` of the tip (see the module docs)."""
    length = curve.length
    # the sampling step along the axis: about half a pixel there
    tip, tip_tangent = curve.at(length)
    probe = cal.plane_to_pixels(np.array([tip[0], tip[0] + 1e-3 * tip_tangent[0]]))
    px_per_m = max(float(np.linalg.norm(probe[1] - probe[0])) * 1e3, 1.0)
    ds = spacing_px / px_per_m
    s = np.arange(length - before_m, length + after_m + 0.5 * ds, ds)
    c, t = curve.at(s)
    n = curve.normals(t)
    offs = np.array([-OUTER, *INNER, OUTER]) * diameter_m
    plane = (c[None, :, :] + offs[:, None, None] * n[None, :, :]).reshape(-1, 2)
    px = cal.plane_to_pixels(plane).astype(np.float32).reshape(len(offs), len(s), 2)
    h, w = image.shape[:2]
    inside = (px[..., 0] >= 0) & (px[..., 0] <= w - 1) & (px[..., 1] >= 0) & \
        (px[..., 1] <= h - 1)
    v = cv2.remap(image, px[..., 0], px[..., 1], cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    k = max(1, int(round(1.5 / spacing_px)))          # smooth over about 1.5 px
    if k > 1:
        v = cv2.blur(v, (k, 1), borderType=cv2.BORDER_REPLICATE)
    if v.ndim == 2:                                   # a grey frame: one channel
        v = v[:, :, None]
    channels = v.shape[2]
    left, right = v[0], v[-1]
    ok_all = inside.all(axis=0)
    head = int(np.count_nonzero(s < length - 0.5 * before_m))   # surely on the tube
    clear = int(np.ceil(0.5 * diameter_m / ds))
    least_clear = int(np.ceil(0.2 * diameter_m / ds))
    floor = min_contrast * np.sqrt(channels)
    ends, levels = [], []
    for row in v[1:-1]:
        diff = np.minimum(np.linalg.norm(row - left, axis=1), np.linalg.norm(row - right, axis=1))
        level = percentile(diff[:max(head, 3)], 60)
        if level < floor:
            return EndCheck(None, level / np.sqrt(channels),
                            'the tube is not seen up to its tip')
        on = (diff >= 0.5 * level) & ok_all
        # the last sample on the tube that is followed by a clear stretch (or the border)
        j = _end_index(on, ok_all, max(head - 1, 0), clear, least_clear)
        if isinstance(j, str):
            return EndCheck(None, level / np.sqrt(channels), j)
        ends.append(j)
        levels.append(level / np.sqrt(channels))
    end_idx = median(ends)
    end_m = float(s[0] + end_idx * ds)
    res = EndCheck(end_m, float(min(levels)),
                   line_ends_m=tuple(float(s[0] + j * ds) for j in ends))
    off = end_m - length
    if off > tolerance_m:
        res.problem = (f'the tube runs on {1000 * off:.2f} mm past where its length puts the '
                       'tip')
    elif off < -tolerance_m:
        res.problem = (f'the tube ends {1000 * -off:.2f} mm before where its length puts the '
                       'tip: tip hidden or cut')
    return res


def _end_index(on: np.ndarray, ok: np.ndarray, first: int, clear: int, least_clear: int
               ) -> float | str:
    """Sub-sample index where the tube's samples stop for good (the first one from
    ``first`` on that is followed by ``clear`` samples off the tube), or the problem."""
    n = len(on)
    # tube samples from j on (plain lists: read one by one below)
    run = np.concatenate([np.cumsum(on[::-1])[::-1], [0]]).tolist()
    on = on.tolist()
    for j in range(first, n):
        if not on[j]:
            continue
        stop = min(n, j + 1 + clear)
        if run[j + 1] - run[stop] > 0:
            continue                                   # the tube goes on within `clear`
        visible = int(np.count_nonzero(ok[j + 1:stop]))
        if stop - j - 1 < clear:
            return 'the tube runs on past the tip'
        if visible < clear and visible < least_clear:
            return 'tip at the image border'
        return float(j) + 0.5
    return 'the tube is not seen up to its tip'

"""Draw a tracking result on its frame (the camera node's debug image)."""

from __future__ import annotations

import cv2
import numpy as np

from scan_ros.tracking.tracker import TrackResult

GREEN, YELLOW, CYAN = (60, 200, 60), (0, 220, 255), (230, 200, 0)


def annotate(image: np.ndarray, result: TrackResult | None, base_px: np.ndarray | None = None,
             text: str = '') -> np.ndarray:
    """A copy of ``image``: the walk (green, bridged yellow), the tip (white cross), the state
    and the confidence."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    h = out.shape[0]
    scale = max(0.4, h / 900.0)
    thick = max(1, int(round(h / 400)))
    if base_px is not None:
        cv2.drawMarker(out, tuple(int(v) for v in np.round(base_px)), CYAN, cv2.MARKER_SQUARE,
                       int(12 * scale), thick)
    if result is not None and result.trace is not None and len(result.trace.points_px) > 1:
        pts = result.trace.points_px
        seen = result.trace.measured
        for i in range(1, len(pts)):
            colour = GREEN if seen[i] else YELLOW
            cv2.line(out, tuple(int(v) for v in np.round(pts[i - 1])),
                     tuple(int(v) for v in np.round(pts[i])), colour, thick, cv2.LINE_AA)
    if result is not None and result.ok and result.tip_px is not None:
        tip = tuple(int(v) for v in np.round(result.tip_px))
        cv2.drawMarker(out, tip, (0, 0, 0), cv2.MARKER_CROSS, int(24 * scale), thick + 3)
        cv2.drawMarker(out, tip, (255, 255, 255), cv2.MARKER_CROSS, int(24 * scale), thick + 1)
    if result is not None:
        state = result.state if result.ok else f'{result.state}: {result.reason}'
        if result.ok and result.tip_m is not None:
            state += f'  tip x {1000 * result.tip_m[0]:.2f} z {1000 * result.tip_m[2]:.2f} mm'
        if result.factors:
            state += f'  confidence {result.confidence:.2f}'
        text = f'{text}  {state}' if text else state
    if text:
        cv2.putText(out, text, (8, int(24 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale,
                    (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(out, text, (8, int(24 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale,
                    (255, 255, 255), thick, cv2.LINE_AA)
    return out

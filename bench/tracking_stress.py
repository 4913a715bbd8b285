"""Harder versions of a realistic frame, for bench_tracking_realistic.py ``--stress``.

Each stress changes one thing the real bench varies, on the rendered frame (and, where the
pixels move, on its calibration too, as a user calibrating that camera would get it):

* photometric: ``gamma_dark`` / ``gamma_bright`` (gamma 1.7 / 0.6), ``low_contrast`` (half
  the contrast, a little brighter), ``blur`` (a further Gaussian blur of 1.2 px),
  ``noise`` (Gaussian noise of 6 grey levels and JPEG quality 60 again);
* geometric: ``shift`` (the image moved by a fraction of a pixel), ``scale`` (the image 80 %
  as large), each with the calibration moved and scaled with it;
* clutter near the tip, drawn from the ground truth: ``blobs`` (six marker-coloured dots of
  the marker's size on the background 2.5 to 8 mm from the tip, none within 1.2 diameters
  of the tube; red without a marker), ``mat`` (the background tinted to the marker's colour
  with grid lines of it every 10 mm, a cutting mat; the tube left alone), ``mat_under`` (the
  same mat under the tube and the marker, one grid line running past the marker's rim
  0 - 0.3 mm from it), ``rod_side`` (a
  bar of the tube's colour and width beside the last 8 mm, 0.6 diameters off its side, and
  on 4 mm past the tip),
  ``rod_ahead`` (one starting 1.5 diameters past the tip, 20 deg off the tip's direction),
  ``rod_cross`` (one crossing the tube 5 mm before the tip at 60 deg).

Every stress is seeded by the frame's name, so a run is repeatable. Nothing here is used by
the tracker or the tests.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import cv2
import numpy as np

from scan_ros.tracking.calibration import PlaneCalibration
from scan_ros.tracking.marker import MARKER_HUE_DEG

Stressed = tuple[np.ndarray, PlaneCalibration]


def _rng(case, name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(f'{case.name}/{name}'.encode()))


def _lut(image: np.ndarray, f: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    x = np.arange(256, dtype=np.float64) / 255.0
    table = np.clip(np.round(255.0 * f(x)), 0, 255).astype(np.uint8)
    return cv2.LUT(image, table)


def _rejpeg(image: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode('.jpg', image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else image


def _moved(cal: PlaneCalibration, m: np.ndarray, width: int, height: int) -> PlaneCalibration:
    """The calibration of the image whose pixels are ``m`` (3x3, affine) times the old."""
    k = None if cal.camera_matrix is None else m @ cal.camera_matrix
    h = cal.homography @ np.linalg.inv(m)
    return PlaneCalibration(width, height, h / h[2, 2], k, cal.dist_coeffs, cal.method,
                            cal.rms_px, dict(cal.info))


def _shift(case, cal: PlaneCalibration) -> Stressed:
    rng = _rng(case, 'shift')
    d = rng.uniform(0.2, 0.8, 2) * rng.choice([-1.0, 1.0], 2)
    m = np.array([[1.0, 0.0, d[0]], [0.0, 1.0, d[1]], [0.0, 0.0, 1.0]])
    h, w = case.image.shape[:2]
    img = cv2.warpAffine(case.image, m[:2], (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    return img, _moved(cal, m, w, h)


def _scale(case, cal: PlaneCalibration) -> Stressed:
    s = 0.8
    h, w = case.image.shape[:2]
    nw, nh = int(round(w * s)), int(round(h * s))
    sx, sy = nw / w, nh / h
    img = cv2.resize(case.image, (nw, nh), interpolation=cv2.INTER_AREA)
    # pixel centres: x' + 0.5 = (x + 0.5) * s
    m = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return img, _moved(cal, m, nw, nh)


def _tip_frame(case) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Tip, unit tangent and left normal in the plane, and the tube's diameter [m]."""
    tip = np.asarray(case.truth['tip_m'], float)
    t = np.asarray(case.truth['tip_tangent'], float)
    t = t / np.linalg.norm(t)
    return tip, t, np.array([-t[1], t[0]]), 0.0032


def _tube_colour(case, cal: PlaneCalibration) -> np.ndarray:
    bb = np.asarray(case.truth['backbone_m'], float)
    mid = bb[len(bb) // 3: 2 * len(bb) // 3]
    px = np.round(cal.plane_to_pixels(mid)).astype(int)
    h, w = case.image.shape[:2]
    px = px[(px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)]
    if len(px) == 0:
        return np.array([128.0, 128.0, 128.0])
    return np.median(case.image[px[:, 1], px[:, 0]].astype(float), axis=0)


def _paint(image: np.ndarray, mask: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """``colour`` over ``image`` where ``mask`` (float 0-1, drawn sharp) is, softened by
    the camera's blur."""
    alpha = cv2.GaussianBlur(mask, (0, 0), 0.8)[..., None]
    out = image.astype(np.float32) * (1.0 - alpha) + alpha * colour.astype(np.float32)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _bar(cal: PlaneCalibration, shape: tuple, a: np.ndarray, b: np.ndarray,
         width_m: float) -> np.ndarray:
    """A sharp mask of the bar from ``a`` to ``b`` (plane) of ``width_m``, 4x supersampled."""
    t = (b - a) / np.linalg.norm(b - a)
    n = np.array([-t[1], t[0]]) * 0.5 * width_m
    s = np.linspace(0.0, 1.0, 24)[:, None]
    side1 = a + s * (b - a) + n
    side2 = (a + s * (b - a) - n)[::-1]
    poly = cal.plane_to_pixels(np.vstack([side1, side2]))
    h, w = shape[:2]
    big = np.zeros((4 * h, 4 * w), np.uint8)
    cv2.fillPoly(big, [np.round(4 * (poly + 0.5) - 0.5).astype(np.int32)], 255)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def _rod(kind: str) -> Callable:
    def stress(case, cal: PlaneCalibration) -> Stressed:
        tip, t, n, d = _tip_frame(case)
        side = _rng(case, kind).choice([-1.0, 1.0])
        if kind == 'rod_side':
            off = side * 1.6 * d * n
            a, b = tip - 0.008 * t + off, tip + 0.004 * t + off
        elif kind == 'rod_ahead':
            c, s = np.cos(np.radians(20.0)), side * np.sin(np.radians(20.0))
            u = np.array([c * t[0] - s * t[1], s * t[0] + c * t[1]])
            a = tip + 1.5 * d * t
            b = a + 0.010 * u
        else:   # rod_cross: through the truth backbone 5 mm before the tip
            bb = np.asarray(case.truth['backbone_m'], float)
            p = bb[-21]                      # 0.25 mm spacing: 5 mm before the tip
            tb = bb[-20] - bb[-22]
            tb /= np.linalg.norm(tb)
            c, s = np.cos(np.radians(60.0)), side * np.sin(np.radians(60.0))
            u = np.array([c * tb[0] - s * tb[1], s * tb[0] + c * tb[1]])
            a, b = p - 0.008 * u, p + 0.008 * u
        mask = _bar(cal, case.image.shape, a, b, d)
        return _paint(case.image, mask, _tube_colour(case, cal)), cal
    return stress


def _blobs(case, cal: PlaneCalibration) -> Stressed:
    rng = _rng(case, 'blobs')
    tip, _, _, d = _tip_frame(case)
    colour_name = case.tracker.get('marker_color', 'none')
    colour_name = colour_name if colour_name in MARKER_HUE_DEG else 'red'
    hue = MARKER_HUE_DEG[colour_name] / 2.0
    diameter = float(case.tracker.get('marker_diameter_m', 0.0025))
    bb = np.asarray(case.truth['backbone_m'], float)
    h, w = case.image.shape[:2]
    big = np.zeros((4 * h, 4 * w), np.uint8)
    placed = 0
    for _ in range(200):
        if placed == 6:
            break
        r, a = rng.uniform(0.0025, 0.008), rng.uniform(0.0, 2 * np.pi)
        c = tip + r * np.array([np.cos(a), np.sin(a)])
        if np.min(np.linalg.norm(bb - c, axis=1)) < 1.2 * d + 0.5 * diameter:
            continue
        ring = c + 0.5 * diameter * np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 32)),
                                                     np.sin(np.linspace(0, 2 * np.pi, 32))])
        poly = cal.plane_to_pixels(ring)
        cv2.fillPoly(big, [np.round(4 * (poly + 0.5) - 0.5).astype(np.int32)], 255)
        placed += 1
    mask = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    value = int(rng.uniform(150, 230))
    bgr = cv2.cvtColor(np.uint8([[[hue, 210, value]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return _paint(case.image, mask, bgr.astype(float)), cal


def _mat(case, cal: PlaneCalibration) -> Stressed:
    """The background tinted towards the marker's colour (red without one), with grid lines
    of it every 10 mm (a cutting mat of the marker's colour); the tube is left alone."""
    colour_name = case.tracker.get('marker_color', 'none')
    colour_name = colour_name if colour_name in MARKER_HUE_DEG else 'red'
    hue = MARKER_HUE_DEG[colour_name] / 2.0
    h, w = case.image.shape[:2]
    bb = np.asarray(case.truth['backbone_m'], float)
    tube = np.zeros((h, w), np.uint8)
    pts = cal.plane_to_pixels(bb)
    ppm = cal.px_per_m(bb[len(bb) // 2])
    cv2.polylines(tube, [np.round(pts).astype(np.int32)], False, 255,
                  int(np.ceil(1.4 * 0.0032 * ppm)))
    xs, zs = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    plane = cal.pixels_to_plane(np.column_stack([xs.ravel(), zs.ravel()])).reshape(h, w, 2)
    grid = (np.abs(((plane + 0.005) % 0.010) - 0.005) < 0.0004).any(axis=2)
    bgr = cv2.cvtColor(np.uint8([[[hue, 200, 170]]]), cv2.COLOR_HSV2BGR)[0, 0].astype(float)
    alpha = np.where(grid, 0.8, 0.35).astype(np.float32)
    alpha[tube > 0] = 0.0
    return _paint(case.image, alpha, bgr), cal


def _mat_under(case, cal: PlaneCalibration) -> Stressed:
    """A cutting mat of the marker's colour under the tube and the marker (neither painted
    over: the mat lies behind them; a painted dot is on the tube), its grid placed so that
    one line runs past the marker (the tip without one) with its near edge 0 - 0.3 mm from
    the marker's rim: where a marker's blob merges with a line of its own colour."""
    colour_name = case.tracker.get('marker_color', 'none')
    colour_name = colour_name if colour_name in MARKER_HUE_DEG else 'red'
    hue = MARKER_HUE_DEG[colour_name] / 2.0
    rng = _rng(case, 'mat_under')
    h, w = case.image.shape[:2]
    bb = np.asarray(case.truth['backbone_m'], float)
    marker = case.truth.get('marker')
    centre = np.asarray(marker['centre_m'] if marker else case.truth['tip_m'], float)
    radius = 0.5 * float(marker['diameter_m']) if marker else 0.0
    # what lies in front of the mat: the tube's outline and the marker's disc, drawn 4x
    # supersampled (the mat shows up to their edges)
    ppm = cal.px_per_m(bb[len(bb) // 2])
    big = np.zeros((4 * h, 4 * w), np.uint8)
    cv2.polylines(big, [np.round(4 * (cal.plane_to_pixels(bb) + 0.5) - 0.5).astype(np.int32)],
                  False, 255, int(round(4 * 0.0032 * ppm)))
    if marker and marker['kind'] == 'bead':
        c = 4 * (np.asarray(marker['centre_px'], float) + 0.5) - 0.5
        cv2.circle(big, tuple(int(round(v)) for v in c), int(round(4 * radius * ppm)), 255, -1)
    front = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    half_line = 0.0004
    axis = int(rng.integers(2))                     # a line of constant x or of constant z
    side = rng.choice([-1.0, 1.0])
    line_at = centre[axis] + side * (radius + rng.uniform(0.0, 0.0003) + half_line)
    offset = np.zeros(2)
    offset[axis] = -line_at
    xs, zs = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    plane = cal.pixels_to_plane(np.column_stack([xs.ravel(), zs.ravel()])).reshape(h, w, 2)
    grid = (np.abs(((plane + offset + 0.005) % 0.010) - 0.005) < half_line).any(axis=2)
    bgr = cv2.cvtColor(np.uint8([[[hue, 200, 170]]]), cv2.COLOR_HSV2BGR)[0, 0].astype(float)
    alpha = np.where(grid, 0.8, 0.35).astype(np.float32) * (1.0 - front)
    return _paint(case.image, alpha, bgr), cal


def _photo(f: Callable[[np.ndarray], np.ndarray]) -> Callable:
    return lambda case, cal: (f(case.image), cal)


def _noise(case, cal: PlaneCalibration) -> Stressed:
    rng = _rng(case, 'noise')
    img = case.image.astype(np.float32) + rng.normal(0.0, 6.0, case.image.shape)
    return _rejpeg(np.clip(np.round(img), 0, 255).astype(np.uint8), 60), cal


STRESSES: dict[str, Callable] = {
    'gamma_dark': _photo(lambda im: _lut(im, lambda x: x ** 1.7)),
    'gamma_bright': _photo(lambda im: _lut(im, lambda x: x ** 0.6)),
    'low_contrast': _photo(lambda im: _lut(im, lambda x: 0.5 * (x - 0.5) + 0.56)),
    'blur': _photo(lambda im: cv2.GaussianBlur(im, (0, 0), 1.2)),
    'noise': _noise,
    'shift': _shift,
    'scale': _scale,
    'blobs': _blobs,
    'mat': _mat,
    'mat_under': _mat_under,
    'rod_side': _rod('rod_side'),
    'rod_ahead': _rod('rod_ahead'),
    'rod_cross': _rod('rod_cross'),
}


def stressed(case, name: str, cal: PlaneCalibration) -> Stressed:
    """The frame of ``case`` under the stress ``name`` and the calibration that goes with
    it (``cal``, moved with the pixels for ``shift`` / ``scale``)."""
    return STRESSES[name](case, cal)

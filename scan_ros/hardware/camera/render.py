"""Render camera images of the manipulator from its shape, with known ground truth.

The manipulator is drawn as its silhouette seen by a :class:`CameraModel`: a tube of the
real diameter along a smooth centreline through the shape's disk frames, the disks as
bands, the cross-axis notches as an X in every flexure, an optional coloured bead at the tip,
the base block, then lighting changes, blur and sensor noise. A checkerboard in the bending
plane can be rendered too, for calibration tests. Pure numpy/OpenCV.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from scan_ros.tracking.calibration import CameraModel

SHIFT = 4                 # fractional bits of OpenCV drawing coordinates (1/16 px)
ONE = 1 << SHIFT

# BGR colours of the tip markers the tracker knows (saturated, as a painted bead would be)
MARKER_BGR = {
    'red': (40, 40, 210), 'orange': (30, 130, 235), 'yellow': (40, 210, 220),
    'green': (60, 180, 40), 'cyan': (200, 190, 40), 'blue': (200, 70, 30),
    'magenta': (190, 50, 190),
}


@dataclass
class RenderStyle:
    """What the simulated bench looks like (sizes in metres, colours BGR 0-255)."""

    diameter_m: float = 0.0032
    disk_height_m: float = 0.0004
    background_bgr: tuple = (200, 204, 206)
    background_texture: float = 5.0        # std of the static paper texture [grey levels]
    background_gradient: float = 25.0      # left-right brightness ramp [grey levels]
    tube_bgr: tuple = (78, 80, 84)
    highlight_bgr: tuple = (112, 114, 118)
    disk_bgr: tuple = (92, 94, 98)
    notch_bgr: tuple = (104, 106, 110)
    base_bgr: tuple = (40, 42, 45)
    base_height_m: float = 0.005           # rigid robot base below the first frame
    mount_width_m: float = 0.008           # the holder the robot base sits in
    mount_height_m: float = 0.006
    marker: str = 'none'                   # a key of MARKER_BGR or 'none'
    marker_diameter_m: float = 0.0035
    marker_offset_m: float = 0.0           # bead centre beyond the tip along the tip axis
    noise_std: float = 4.0                 # sensor noise [grey levels]
    blur_sigma_px: float = 0.8
    lighting_variation: float = 0.0        # relative brightness swing over the sequence
    lighting_period_frames: int = 60


@dataclass
class Occluder:
    """Something in front of the manipulator: a polygon in the plane (x, z) [m].

    ``behind`` puts it on the table behind the manipulator instead (a cast shadow, a
    ruler or a cable lying under it): drawn first, the manipulator covers it.
    """

    polygon_xz: np.ndarray
    bgr: tuple = (200, 204, 206)
    behind: bool = False


def frames_of(shape: Any) -> np.ndarray:
    """The (n + 1, 4, 4) frames of a Shape-like object or of a frame array."""
    frames = getattr(shape, 'frames', shape)
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[1:] != (4, 4) or len(frames) < 2:
        raise ValueError(f'expected (n + 1, 4, 4) frames, got shape {frames.shape}')
    return frames


def centreline(frames: np.ndarray, per_segment: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Smooth centreline through the disk frames: (M, 3) points and unit tangents.

    Cubic Hermite between successive frame origins with the frames' z axes as tangents.
    """
    p = frames[:, :3, 3]
    t = frames[:, :3, 2]
    s = np.linspace(0.0, 1.0, per_segment, endpoint=False)
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1
    d01, d11 = -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    chord = np.linalg.norm(np.diff(p, axis=0), axis=1)[:, None, None]
    p0, p1 = p[:-1, None, :], p[1:, None, :]
    m0, m1 = t[:-1, None, :] * chord, t[1:, None, :] * chord
    pts = (h00[None, :, None] * p0 + h10[None, :, None] * m0 + h01[None, :, None] * p1
           + h11[None, :, None] * m1)
    tan = (d00[None, :, None] * p0 + d10[None, :, None] * m0 + d01[None, :, None] * p1
           + d11[None, :, None] * m1)
    pts = np.concatenate([pts.reshape(-1, 3), p[-1:]])
    tan = np.concatenate([tan.reshape(-1, 3), t[-1:]])
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    return pts, tan


def _normals(tangents: np.ndarray) -> np.ndarray:
    """In-plane unit normals (the tangent turned about y)."""
    n = np.cross(tangents, np.array([0.0, 1.0, 0.0]))
    return n / np.linalg.norm(n, axis=1, keepdims=True)


class _Canvas:
    """Supersampled drawing in a window of an image, for sub-pixel-exact edges.

    OpenCV's own anti-aliasing fattens shapes by about 0.7 px and snaps edges to whole
    scanlines; here shapes are filled without anti-aliasing at ``k`` times the resolution,
    shrunk by half a sub-pixel (the fill includes boundary pixels), and area-averaged down.
    Edges land within about 0.1 px of where they should.
    """

    def __init__(self, image: np.ndarray, boxes: list[np.ndarray], k: int) -> None:
        h, w = image.shape[:2]
        pts = np.concatenate([b.reshape(-1, 2) for b in boxes])
        x0, y0 = np.floor(pts.min(axis=0)).astype(int) - 4
        x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 5
        self.x0, self.y0 = max(0, x0), max(0, y0)
        self.x1, self.y1 = min(w, x1), min(h, y1)
        self.k = k
        self.image = image
        self.empty = self.x1 <= self.x0 or self.y1 <= self.y0
        if not self.empty:
            roi = image[self.y0:self.y1, self.x0:self.x1]
            self.big = cv2.resize(roi, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)

    @property
    def shrink_px(self) -> float:
        """How much every shape must be eroded, in original pixels."""
        return 0.5 / self.k

    def fix(self, px: np.ndarray) -> np.ndarray:
        j = (np.asarray(px, float).reshape(-1, 2) - (self.x0, self.y0) + 0.5) * self.k - 0.5
        return np.round(j * ONE).astype(np.int32).reshape(-1, 1, 2)

    def poly(self, px: np.ndarray, bgr: tuple) -> None:
        if not self.empty:
            cv2.fillPoly(self.big, [self.fix(px)], bgr, cv2.LINE_8, SHIFT)

    def line(self, a: np.ndarray, b: np.ndarray, bgr: tuple, width_px: float) -> None:
        if not self.empty:
            ends = self.fix(np.array([a, b])).reshape(-1, 2)
            cv2.line(self.big, tuple(int(v) for v in ends[0]), tuple(int(v) for v in ends[1]),
                     bgr, max(1, int(round(width_px * self.k))), cv2.LINE_8, SHIFT)

    def circle(self, centre: np.ndarray, radius_px: float, bgr: tuple) -> None:
        if not self.empty:
            c = self.fix(np.asarray(centre)[None]).ravel()
            r = int(round((radius_px * self.k - 0.5) * ONE))
            cv2.circle(self.big, (int(c[0]), int(c[1])), max(r, 1), bgr, -1, cv2.LINE_8, SHIFT)

    def done(self) -> np.ndarray:
        if not self.empty:
            small = cv2.resize(self.big, (self.x1 - self.x0, self.y1 - self.y0),
                               interpolation=cv2.INTER_AREA)
            self.image[self.y0:self.y1, self.x0:self.x1] = small
        return self.image


class ManipulatorRenderer:
    """Draws the manipulator for one camera; keeps the static background and noise buffer."""

    def __init__(self, camera: CameraModel, style: RenderStyle | None = None,
                 seed: int = 0) -> None:
        self.camera = camera
        self.style = style or RenderStyle()
        self._rng = np.random.default_rng(seed)
        h, w = camera.height, camera.width
        st = self.style
        cv2.setRNGSeed(int(seed))
        bg = np.empty((h, w, 3), np.float32)
        bg[:] = np.asarray(st.background_bgr, np.float32)
        ramp = np.linspace(-0.5, 0.5, w, dtype=np.float32) * st.background_gradient
        bg += ramp[None, :, None]
        if st.background_texture > 0:
            tex = np.empty((h // 4 + 1, w // 4 + 1), np.float32)
            cv2.randn(tex, 0.0, st.background_texture)
            tex = cv2.resize(tex, (w, h), interpolation=cv2.INTER_LINEAR)
            bg += tex[:, :, None]
        self._background = np.clip(bg, 0, 255).astype(np.uint8)
        self._margin = 32
        self._noise = None
        if st.noise_std > 0:
            m = self._margin
            self._noise = np.empty((h + 2 * m, w + 2 * m, 3), np.int16)
            cv2.randn(self._noise, 0.0, st.noise_std)
        self._ramp = np.repeat(np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, :], h, 0)

    # --- geometry -----------------------------------------------------------------------
    def _project(self, pts: np.ndarray) -> np.ndarray:
        return self.camera.project(pts)

    def _plane_poly(self, xz: np.ndarray) -> np.ndarray:
        xz = np.asarray(xz, dtype=float).reshape(-1, 2)
        return self._project(np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]]))

    def _px_per_m(self, p: np.ndarray) -> float:
        d = 1e-3
        q = self._project(np.array([p, p + (d, 0.0, 0.0), p + (0.0, 0.0, d)]))
        return float((np.linalg.norm(q[1] - q[0]) + np.linalg.norm(q[2] - q[0])) / 2 / d)

    # --- drawing ------------------------------------------------------------------------
    def draw_scene(self, shape: Any, occluders: Sequence[Occluder] = ()) -> np.ndarray:
        """The noiseless, unblurred image of one shape."""
        st = self.style
        frames = frames_of(shape)
        r = st.diameter_m / 2
        ppm = self._px_per_m(frames[0][:3, 3])
        k = 4 if st.diameter_m * ppm <= 40 else 2
        shrink = 0.5 / k / ppm                     # the canvas' erosion, in metres
        base = frames[0]
        bx, bz, o = base[:3, 0], base[:3, 2], base[:3, 3]
        hb, hm = st.base_height_m, st.base_height_m + st.mount_height_m
        hw = st.mount_width_m / 2
        block = self._project(np.array([
            o + r * bx, o + r * bx - hb * bz, o + hw * bx - hb * bz, o + hw * bx - hm * bz,
            o - hw * bx - hm * bz, o - hw * bx - hb * bz, o - r * bx - hb * bz, o - r * bx]))
        pts, tan = centreline(frames)
        pts[0] += shrink * tan[0]
        pts[-1] -= shrink * tan[-1]
        nrm = _normals(tan)
        re = r - shrink
        outline = self._project(np.concatenate([pts + re * nrm, (pts - re * nrm)[::-1]]))
        boxes = [block, outline]
        occ_px = [self._plane_poly(occ.polygon_xz) for occ in occluders]
        boxes += occ_px
        marker = None
        if st.marker != 'none':
            tip = frames[-1][:3, 3] + st.marker_offset_m * frames[-1][:3, 2]
            c = self._project(tip[None])[0]
            rad = st.marker_diameter_m / 2 * self._px_per_m(tip)
            marker = (c, rad)
            boxes.append(np.array([c - rad, c + rad]))
        canvas = _Canvas(self._background.copy(), boxes, k)
        for occ, px in zip(occluders, occ_px, strict=True):
            if occ.behind:
                canvas.poly(px, occ.bgr)
        canvas.poly(block, st.base_bgr)
        canvas.poly(outline, st.tube_bgr)
        stripe = np.concatenate([pts + 0.45 * r * nrm, (pts + 0.1 * r * nrm)[::-1]])
        canvas.poly(self._project(stripe), st.highlight_bgr)
        self._draw_joints(canvas, frames, re, ppm)
        if marker is not None:
            canvas.circle(marker[0], marker[1], MARKER_BGR[st.marker])
        for occ, px in zip(occluders, occ_px, strict=True):
            if not occ.behind:
                canvas.poly(px, occ.bgr)
        return canvas.done()

    def _draw_joints(self, canvas: _Canvas, frames: np.ndarray, r: float, ppm: float) -> None:
        st = self.style
        for k in range(1, len(frames)):
            p, z, x = frames[k][:3, 3], frames[k][:3, 2], frames[k][:3, 0]
            lo = p - st.disk_height_m * z
            disk = np.array([lo - r * x, lo + r * x, p + r * x, p - r * x])
            canvas.poly(self._project(disk), st.disk_bgr)
            # the flexure below this disk: the two crossed beams of the notch, as an X
            q, xq = frames[k - 1][:3, 3], frames[k - 1][:3, 0]
            a0, a1 = q + 0.15 * (lo - q) - 0.7 * r * xq, lo - 0.15 * (lo - q) + 0.7 * r * x
            b0, b1 = q + 0.15 * (lo - q) + 0.7 * r * xq, lo - 0.15 * (lo - q) - 0.7 * r * x
            ends = self._project(np.array([a0, a1, b0, b1]))
            canvas.line(ends[0], ends[1], st.notch_bgr, 0.00022 * ppm)
            canvas.line(ends[2], ends[3], st.notch_bgr, 0.00022 * ppm)

    def finish(self, img: np.ndarray, frame_index: int = 0) -> np.ndarray:
        """Lighting change, optical blur and sensor noise (in that order)."""
        st = self.style
        if st.lighting_variation > 0:
            phase = 2 * np.pi * frame_index / max(1, st.lighting_period_frames)
            gain = 1.0 + st.lighting_variation * np.sin(phase)
            img = cv2.convertScaleAbs(img, alpha=gain, beta=0.0)
            tilt = 60.0 * st.lighting_variation * np.cos(0.7 * phase)
            img = cv2.add(img, cv2.merge([self._ramp * tilt] * 3), dtype=cv2.CV_8U)
        if st.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), st.blur_sigma_px)
        if self._noise is not None:
            m = self._margin
            dy, dx = self._rng.integers(0, 2 * m + 1, size=2)
            h, w = img.shape[:2]
            img = cv2.add(img, self._noise[dy:dy + h, dx:dx + w], dtype=cv2.CV_8U)
        return img

    def render_empty(self, frame_index: int = 0) -> np.ndarray:
        """A frame of the bench with no manipulator in view."""
        return self.finish(self._background.copy(), frame_index)

    def render(self, shape: Any, frame_index: int = 0,
               occluders: Sequence[Occluder] = ()) -> np.ndarray:
        """One camera frame (BGR uint8) of the manipulator in ``shape``."""
        return self.finish(self.draw_scene(shape, occluders), frame_index)


def render_checkerboard(camera: CameraModel, cols: int, rows: int, square_m: float,
                        first_corner_xz: Sequence[float] = (-0.02, 0.0), y_m: float = 0.0,
                        noise_std: float = 3.0, blur_sigma_px: float = 0.7,
                        seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A checkerboard with ``cols`` x ``rows`` inner corners in the plane y = ``y_m``.

    The board's X axis runs along +x, its Y axis along -z (so row 0 is at the top of the
    image). Returns the image and the true (x, z) plane coordinates [m] of the inner corners
    in findChessboardCorners order (row by row).
    """
    h, w = camera.height, camera.width
    img = np.full((h, w, 3), 190, np.uint8)
    x0, z0 = first_corner_xz

    def to_px(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        xs = x0 + np.asarray(ix, float) * square_m
        zs = z0 - np.asarray(iy, float) * square_m
        return camera.project(np.column_stack([xs, np.full(len(xs), y_m), zs]))

    border = to_px(np.array([-1.6, cols + 0.6, cols + 0.6, -1.6]),
                   np.array([-1.6, -1.6, rows + 0.6, rows + 0.6]))
    canvas = _Canvas(img, [border], 4)
    canvas.poly(border, (245, 245, 245))
    for j in range(-1, rows):
        for i in range(-1, cols):
            if (i + j) % 2 == 0:
                sq = np.array([[i, j], [i + 1, j], [i + 1, j + 1], [i, j + 1]], float)
                canvas.poly(to_px(sq[:, 0], sq[:, 1]), (25, 25, 25))
    img = canvas.done()
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if noise_std > 0:
        rng = np.random.default_rng(seed)
        img = np.clip(img + rng.normal(0, noise_std, img.shape), 0, 255).astype(np.uint8)
    iy, ix = np.meshgrid(np.arange(rows), np.arange(cols), indexing='ij')
    truth = np.column_stack([x0 + ix.ravel() * square_m, z0 - iy.ravel() * square_m])
    return img, truth


@dataclass
class ArcShape:
    """A constant-curvature test shape with the manipulator's disk layout.

    ``frames`` follow the model's convention: base top, then the top of each disk; each
    joint bends ``angle / joints`` about +y at the middle of its flexure.
    """

    angle_rad: float
    joints: int = 19
    flexure_m: float = 0.0016
    disk_m: float = 0.0004
    base_m: float = 0.005
    frames: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.frames = arc_frames(self.angle_rad, self.joints, self.flexure_m, self.disk_m,
                                 self.base_m)

    @property
    def tip_position_m(self) -> np.ndarray:
        return self.frames[-1, :3, 3].copy()


def arc_frames(angle_rad: float, joints: int = 19, flexure_m: float = 0.0016,
               disk_m: float = 0.0004, base_m: float = 0.005) -> np.ndarray:
    """(joints + 1, 4, 4) frames of a uniformly bent manipulator (positive bends toward +x).

    The first frame is the top of the ``base_m`` robot base, as in the model.
    """
    def trans(z: float) -> np.ndarray:
        m = np.eye(4)
        m[2, 3] = z
        return m

    c, s = np.cos(angle_rad / joints), np.sin(angle_rad / joints)
    rot = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    step = trans(flexure_m / 2) @ rot @ trans(flexure_m / 2 + disk_m)
    frames = [trans(base_m)]
    for _ in range(joints):
        frames.append(frames[-1] @ step)
    return np.array(frames)

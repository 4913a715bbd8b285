"""What a USB camera does between the light reaching the lens and the MJPG frame.

In order: lens blur (a small symmetric point spread), lateral chromatic aberration (red and
blue magnified slightly differently about the image centre), vignetting (cos^4 fall-off and
a lens term), exposure (fixed per set-up), a Bayer mosaic (RGGB) with shot and read noise,
10-bit quantisation, OpenCV's demosaicing, white balance, a colour matrix, the sRGB tone
curve, the camera's sharpening (unsharp mask, which leaves halos at edges), 8 bits, and
JPEG compression with 4:2:0 chroma. Symmetric blurs keep the centre of a silhouette where it
was, so the ground truth does not move.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SensorSpec:
    exposure: float = 1.0            # scale from scene radiance to sensor full scale
    lens_blur_px: float = 0.6        # sigma of the lens point spread [px]
    chromatic_px: float = 0.3        # red/blue shift at the image corner [px]
    vignetting: float = 0.25         # extra fall-off at the corner (0 = none)
    full_well: float = 4000.0        # electrons at full scale (lower = noisier)
    read_noise: float = 4.0          # electrons
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)   # R, G, B gains
    saturation: float = 1.15
    sharpen: float = 0.5             # unsharp-mask amount
    jpeg_quality: int = 85
    noise: bool = True
    jpeg: bool = True


def plain() -> SensorSpec:
    """No blur, noise, vignetting or compression: for checking geometry."""
    return SensorSpec(lens_blur_px=0.0, chromatic_px=0.0, vignetting=0.0, noise=False,
                      sharpen=0.0, jpeg=False, saturation=1.0)


@functools.lru_cache(maxsize=8)
def vignette(width: int, height: int, fx: float, amount: float) -> np.ndarray:
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((u - (width - 1) / 2) ** 2 + (v - (height - 1) / 2) ** 2) / fx ** 2
    corner = ((width / 2) ** 2 + (height / 2) ** 2) / fx ** 2
    cos4 = 1.0 / (1.0 + r2) ** 2
    return (cos4 * (1.0 - amount * r2 / corner)).astype(np.float32)


def _chromatic(img: np.ndarray, shift_px: float) -> np.ndarray:
    if shift_px == 0.0:
        return img
    h, w = img.shape[:2]
    corner = np.hypot(w / 2, h / 2)
    out = img.copy()
    for channel, sign in ((0, 1.0), (2, -1.0)):     # linear RGB: red out, blue in
        scale = 1.0 + sign * shift_px / corner
        m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), 0.0, scale)
        out[..., channel] = cv2.warpAffine(img[..., channel], m, (w, h), flags=cv2.INTER_LINEAR,
                                           borderMode=cv2.BORDER_REFLECT)
    return out


_LUT_SIZE = 8192
_LUT_X = np.linspace(0.0, 1.0, _LUT_SIZE)
_SRGB_LUT = np.where(_LUT_X <= 0.0031308, 12.92 * _LUT_X,
                     1.055 * np.power(_LUT_X, 1 / 2.4) - 0.055).astype(np.float32)


def _srgb(x: np.ndarray) -> np.ndarray:
    """The sRGB tone curve (a table of 8192 steps, finer than the 8-bit output)."""
    idx = np.clip(x * (_LUT_SIZE - 1) + 0.5, 0, _LUT_SIZE - 1).astype(np.int32)
    return _SRGB_LUT[idx]


def capture(radiance: np.ndarray, spec: SensorSpec, fx: float, rng: np.random.Generator
            ) -> tuple[np.ndarray, bytes | None]:
    """Linear RGB radiance (H, W, 3) -> (BGR uint8 frame as decoded, JPEG bytes or None)."""
    h, w = radiance.shape[:2]
    img = radiance.astype(np.float32)
    if spec.lens_blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), spec.lens_blur_px)
    img = _chromatic(img, spec.chromatic_px)
    if spec.vignetting > 0:
        img *= vignette(w, h, fx, spec.vignetting)[..., None]
    if spec.noise:
        raw = np.empty((h, w), np.float32)
        raw[0::2, 0::2] = img[0::2, 0::2, 0]
        raw[0::2, 1::2] = img[0::2, 1::2, 1]
        raw[1::2, 0::2] = img[1::2, 0::2, 1]
        raw[1::2, 1::2] = img[1::2, 1::2, 2]
        electrons = np.clip(raw, 0.0, 1.0 / spec.exposure, out=raw)
        electrons *= np.float32(spec.exposure * spec.full_well)
        sigma = np.sqrt(electrons + np.float32(spec.read_noise ** 2))
        electrons += rng.standard_normal((h, w), np.float32) * sigma
        electrons *= np.float32(1023.0 / spec.full_well)
        raw10 = np.clip(electrons + 0.5, 0, 1023).astype(np.uint16)
        img = cv2.cvtColor(raw10, cv2.COLOR_BayerBG2RGB).astype(np.float32)
        img *= np.float32(1.0 / 1023.0)
    else:
        img *= spec.exposure
    # white balance and the colour matrix (saturation about the luminance) in one 3x3
    grey = np.array([0.2126, 0.7152, 0.0722], np.float32)
    sat = spec.saturation * np.eye(3, dtype=np.float32) + (1.0 - spec.saturation) * \
        np.repeat(grey[None, :], 3, axis=0)
    img = cv2.transform(img, sat @ np.diag(np.asarray(spec.white_balance, np.float32)))
    out = _srgb(img)
    if spec.sharpen > 0:
        soft = cv2.GaussianBlur(out, (0, 0), 1.0)
        out = cv2.addWeighted(out, 1.0 + spec.sharpen, soft, -spec.sharpen, 0.0)
    out = cv2.cvtColor(cv2.max(out, 0.0), cv2.COLOR_RGB2BGR)
    bgr8 = cv2.convertScaleAbs(out, alpha=255.0)
    if not spec.jpeg:
        return np.ascontiguousarray(bgr8), None
    ok, data = cv2.imencode('.jpg', bgr8, [cv2.IMWRITE_JPEG_QUALITY, int(spec.jpeg_quality)])
    if not ok:
        raise RuntimeError('JPEG encoding failed')
    frame = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return frame, data.tobytes()

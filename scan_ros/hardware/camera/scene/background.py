"""The surface behind the manipulator: a plane y = ``y_m`` (a table, a board, a cloth).

Textures are procedural and evaluated at the plane point every pixel sees, filtered over the
pixel's footprint (lines and ticks by their exact box-filtered coverage, noise by its cell
size), so the background does not alias. Printed things (a ruler's numbers, text on paper)
are drawn with OpenCV into a texture first and sampled the same way. The plane is lit like
the objects: ambient plus every light (Lambert and, for glossy surfaces, a broad sheen),
each light's part kept apart so that shadows can be applied per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from scan_ros.hardware.camera.scene.camera import PinholeCamera
from scan_ros.hardware.camera.scene.shading import Lighting

KINDS = ('light_table', 'dark_cloth', 'wood', 'grey_foam', 'cutting_mat', 'breadboard',
         'paper', 'lightbox', 'plain')


@dataclass(frozen=True)
class Ruler:
    """A ruler lying on the background: centre (x, z) [m], angle of its length to +x [deg]."""

    centre_m: tuple[float, float]
    angle_deg: float
    length_m: float = 0.15
    width_m: float = 0.018
    kind: str = 'steel'      # 'steel' | 'white' | 'yellow'


@dataclass(frozen=True)
class BackgroundSpec:
    kind: str
    y_m: float                                   # plane offset behind the bending plane
    seed: int = 0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rulers: tuple[Ruler, ...] = field(default_factory=tuple)


def coverage(d: np.ndarray, half_width: float, footprint: np.ndarray) -> np.ndarray:
    """Box-filtered coverage of a line of ``half_width`` at distance ``d`` from pixel centres
    of width ``footprint``."""
    lo = np.maximum(d - half_width, -footprint / 2)
    hi = np.minimum(d + half_width, footprint / 2)
    return np.clip((hi - lo) / footprint, 0.0, 1.0)


def _periodic_distance(x: np.ndarray, pitch: float) -> np.ndarray:
    return np.abs((x + pitch / 2) % pitch - pitch / 2)


def value_noise(x: np.ndarray, z: np.ndarray, cell_m: float, seed: int, size: int = 128
                ) -> np.ndarray:
    """Smooth noise in [0, 1] with features ``cell_m`` apart (tiled every size cells)."""
    grid = np.random.default_rng(seed).random((size, size)).astype(np.float32)
    mx = (x / cell_m).astype(np.float32) % size
    mz = (z / cell_m).astype(np.float32) % size
    return cv2.remap(grid, mx, mz, cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)


def fractal(x: np.ndarray, z: np.ndarray, cell_m: float, seed: int, octaves: int,
            footprint: np.ndarray) -> np.ndarray:
    """Sum of noise octaves, each faded out where its cells get smaller than a pixel."""
    out = np.zeros(x.shape, np.float32)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        cell = cell_m / 2 ** k
        fade = np.clip(cell / footprint - 1.0, 0.0, 1.0)
        out += amp * fade * (value_noise(x, z, cell, seed + k) - 0.5)
        total += amp
        amp *= 0.55
    return out / total


def _ruler_texture(ruler: Ruler, per_m: float = 20000.0) -> np.ndarray:
    """(H, W, 3) linear albedo of a ruler, u along its length, v across."""
    w, h = int(ruler.length_m * per_m), int(ruler.width_m * per_m)
    base = {'steel': (0.30, 0.30, 0.31), 'white': (0.72, 0.72, 0.70),
            'yellow': (0.70, 0.52, 0.05)}[ruler.kind]
    tex = np.empty((h, w, 3), np.float32)
    tex[:] = base
    ink = (0.02, 0.02, 0.02)
    mm = per_m / 1000.0
    for i in range(int(ruler.length_m * 1000) - 4):
        x = int(round((i + 2) * mm))
        length = 5.0 if i % 10 == 0 else 3.5 if i % 5 == 0 else 2.2
        cv2.line(tex, (x, 0), (x, int(length * mm)), ink, max(1, int(0.15 * mm)), cv2.LINE_AA)
        if i % 10 == 0 and i > 0:
            cv2.putText(tex, str(i // 10), (x - int(1.2 * mm), int(9.0 * mm)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.09 * mm, ink, max(1, int(0.25 * mm)),
                        cv2.LINE_AA)
    if ruler.kind == 'steel':
        rng = np.random.default_rng(7)
        streak = rng.normal(0, 0.03, w).astype(np.float32)
        tex *= (1.0 + cv2.GaussianBlur(streak.reshape(1, -1), (0, 0), 3))[..., None]
    return tex


def _paper_texture(size_m: tuple[float, float], seed: int, per_m: float = 8000.0
                   ) -> np.ndarray:
    """Printed paper: lines of text and a few ruled lines, centred on the origin."""
    w, h = int(size_m[0] * per_m), int(size_m[1] * per_m)
    tex = np.full((h, w), 0.78, np.float32)
    rng = np.random.default_rng(seed)
    mm = per_m / 1000.0
    letters = 'abcdefghijklmnopqrstuvwxyz'
    y = int(6 * mm)
    while y < h:
        x = int(5 * mm)
        while x < w - 10 * mm:
            word = ''.join(rng.choice(list(letters), rng.integers(2, 9)))
            cv2.putText(tex, word, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.11 * mm, 0.05,
                        max(1, int(0.2 * mm)), cv2.LINE_AA)
            x += int((len(word) * 1.9 + 2.0) * mm)
        y += int(rng.choice([4.5, 4.5, 4.5, 9.0]) * mm)
    return tex


@dataclass
class Background:
    """The lit background of one camera set-up: ``ambient`` (H, W, 3) and one ``key``
    image per light (H, W, 3); ``points`` (H, W, 3) where each pixel meets the plane."""

    spec: BackgroundSpec
    points: np.ndarray
    ambient: np.ndarray
    keys: list[np.ndarray]
    albedo: np.ndarray

    def lit(self, occlusion: list[np.ndarray] | None = None) -> np.ndarray:
        out = self.ambient.copy()
        for k, key in enumerate(self.keys):
            out += key if occlusion is None else key * (1.0 - occlusion[k])[..., None]
        return out


def _albedo(spec: BackgroundSpec, x: np.ndarray, z: np.ndarray, fp: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
    """Albedo (H, W, 3), gloss (H, W), shininess, emission (H, W, 3) or None."""
    kind, seed = spec.kind, spec.seed
    h, w = x.shape
    gloss = np.zeros((h, w), np.float32)
    emission = None
    shininess = 12.0

    def rgb(base: tuple, mod: np.ndarray) -> np.ndarray:
        return np.asarray(base, np.float32) * np.clip(mod, 0, 3)[..., None]

    if kind == 'light_table':
        mod = 1.0 + 0.06 * fractal(x, z, 0.02, seed, 5, fp) + 0.03 * fractal(x, z, 0.0007,
                                                                            seed + 50, 2, fp)
        alb = rgb((0.62, 0.61, 0.58), mod)
        gloss[:] = 0.10
        shininess = 10.0
    elif kind == 'dark_cloth':
        weave = 0.5 + 0.5 * np.sin(x * 2 * np.pi / 6e-4) * np.sin(z * 2 * np.pi / 6e-4)
        weave_cov = np.clip(6e-4 / (2 * fp), 0, 1)
        mod = 1.0 + 0.35 * (weave - 0.5) * weave_cov + 0.25 * fractal(x, z, 0.01, seed, 4, fp)
        alb = rgb((0.028, 0.027, 0.030), mod)
        lint = value_noise(x, z, 0.0004, seed + 90)
        sparse = value_noise(x, z, 0.006, seed + 91) > 0.85
        specks = np.clip((lint - 0.993) / 0.007, 0, 1) * sparse
        alb += 0.2 * specks[..., None] * np.clip(3e-4 / fp, 0.1, 1)[..., None]
    elif kind == 'wood':
        warp = 0.004 * fractal(x, z, 0.03, seed, 3, fp)
        rings = np.sin((z + warp + 0.02 * x) * 2 * np.pi / 1.7e-3)
        fine = fractal(x * 0.15, z * 3.0, 0.003, seed + 20, 3, fp)
        ring_cov = np.clip(1.7e-3 / (3 * fp), 0, 1)
        mod = 1.0 + 0.12 * rings * ring_cov + 0.25 * fine
        alb = rgb((0.50, 0.32, 0.17), mod)
        gloss[:] = 0.18
        shininess = 14.0
    elif kind == 'grey_foam':
        mod = 1.0 + 0.3 * fractal(x, z, 0.0015, seed, 4, fp)
        alb = rgb((0.20, 0.20, 0.21), mod)
    elif kind == 'cutting_mat':
        mod = 1.0 + 0.05 * fractal(x, z, 0.01, seed, 4, fp)
        alb = rgb((0.05, 0.20, 0.10), mod)
        line = np.maximum(coverage(_periodic_distance(x + 0.0043, 0.01), 1.5e-4, fp),
                          coverage(_periodic_distance(z + 0.0071, 0.01), 1.5e-4, fp))
        diag = coverage(_periodic_distance((x - z) / np.sqrt(2), 0.05), 1.0e-4, fp)
        ink = np.maximum(line, 0.7 * diag)[..., None]
        alb = alb * (1 - ink) + ink * np.array([0.45, 0.55, 0.35], np.float32)
        gloss[:] = 0.05
    elif kind == 'breadboard':
        alb = rgb((0.035, 0.035, 0.04), 1.0 + 0.08 * fractal(x * 0.1, z * 4, 0.002, seed, 3, fp))
        pitch = 0.025
        dx = _periodic_distance(x - 0.0031, pitch)
        dz = _periodic_distance(z + 0.0112, pitch)
        r = np.hypot(dx, dz)
        hole = coverage(r, 0.003, fp)
        rim = coverage(r - 0.0033, 3e-4, fp)
        alb = alb * (1 - hole[..., None]) + hole[..., None] * 0.004
        alb = alb * (1 - rim[..., None]) + rim[..., None] * 0.22
        gloss[:] = 0.25
        shininess = 20.0
    elif kind == 'paper':
        size = (float(np.ptp(x)) + 0.02, float(np.ptp(z)) + 0.02)
        tex = _paper_texture(size, seed)
        per = tex.shape[1] / size[0]
        tex = cv2.GaussianBlur(tex, (0, 0), max(0.3, float(np.median(fp)) * per / 2.5))
        mx = ((x - x.min() + 0.01) * per).astype(np.float32)
        mz = ((z.max() + 0.01 - z) * per).astype(np.float32)
        alb = cv2.remap(tex, mx, mz, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        alb = np.repeat(alb[..., None], 3, axis=2) * np.array([1.0, 1.0, 0.97], np.float32)
        gloss[:] = 0.03
    elif kind == 'plain':     # uniform, for checking geometry
        alb = np.full((h, w, 3), 0.5, np.float32)
    elif kind == 'lightbox':
        alb = np.full((h, w, 3), 0.8, np.float32)
        leds = 1.0 + 0.04 * np.cos(x * 2 * np.pi / 0.012) * np.cos(z * 2 * np.pi / 0.012)
        emission = (np.full((h, w, 3), 1.6, np.float32) * leds[..., None]
                    * (1.0 - 0.15 * ((x - x.mean()) / max(float(np.ptp(x)), 1e-3)) ** 2
                       )[..., None])
    else:
        raise ValueError(f'unknown background kind {kind!r} (one of {", ".join(KINDS)})')
    alb = alb * np.asarray(spec.tint, np.float32)
    for ruler in spec.rulers:
        alb, gloss = _lay_ruler(ruler, x, z, fp, alb, gloss)
    return alb.astype(np.float32), gloss, shininess, emission


def _lay_ruler(ruler: Ruler, x: np.ndarray, z: np.ndarray, fp: np.ndarray, alb: np.ndarray,
               gloss: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tex = _ruler_texture(ruler)
    per = tex.shape[1] / ruler.length_m
    tex = cv2.GaussianBlur(tex, (0, 0), max(0.3, float(np.median(fp)) * per / 2.5))
    a = np.radians(ruler.angle_deg)
    ux, uz = np.cos(a), np.sin(a)
    rx, rz = x - ruler.centre_m[0], z - ruler.centre_m[1]
    along = rx * ux + rz * uz + ruler.length_m / 2
    across = -(-rx * uz + rz * ux) + ruler.width_m / 2
    inside = coverage(along - ruler.length_m / 2, ruler.length_m / 2, fp) * \
        coverage(across - ruler.width_m / 2, ruler.width_m / 2, fp)
    sample = cv2.remap(tex, (along * per).astype(np.float32), (across * per).astype(np.float32),
                       cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    k = inside[..., None]
    alb = alb * (1 - k) + sample * k
    g = 0.5 if ruler.kind == 'steel' else 0.15
    return alb, gloss * (1 - inside) + g * inside


def build(spec: BackgroundSpec, cam: PinholeCamera, lighting: Lighting) -> Background:
    """Texture and light the background plane as ``cam`` sees it.

    The texture and light are worked out on 2x2-pixel blocks and interpolated back to
    every pixel: the background lies behind the plane of focus, so the camera sees it a
    little soft anyway. Where every pixel meets the plane is kept exactly (for shadows).
    """
    h2, w2 = (cam.height + 1) // 2, (cam.width + 1) // 2
    v2, u2 = np.mgrid[0:h2, 0:w2].astype(np.float64)
    d = cam.rays_at(2 * u2 + 0.5, 2 * v2 + 0.5)
    pts, t = cam.plane_points(d, spec.y_m)
    fp = (2 * t / cam.fx / np.abs(d[..., 1])).astype(np.float32)  # metres per block
    x, z = pts[..., 0].astype(np.float32), pts[..., 2].astype(np.float32)
    alb, gloss, shininess, emission = _albedo(spec, x, z, fp)
    normal = np.array([0.0, -np.sign(spec.y_m - cam.centre_m[1]), 0.0])
    view = (-d).astype(np.float32)
    up = np.asarray(lighting.room_up, float)
    amb = alb * np.float32(lighting.ambient * (0.55 + 0.45 * float(normal @ up)))
    if emission is not None:
        amb = amb * 0.2 + emission
    keys = []
    for light in lighting.lights:
        ldir, e = lighting.irradiance(light, pts)
        ldir, e = ldir.astype(np.float32), e.astype(np.float32)
        cos = np.clip(ldir @ normal.astype(np.float32), 0.0, None)
        half = ldir + view
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        spec_term = np.clip(half @ normal.astype(np.float32), 0.0, 1.0) ** shininess * \
            (shininess + 8) / 8
        colour = np.asarray(light.colour, np.float32)
        key = (alb * (e * cos)[..., None] + (gloss * e * spec_term * (cos > 0))[..., None]
               ) * colour
        if emission is not None:
            key *= 0.2
        keys.append(key)

    def full(img: np.ndarray) -> np.ndarray:
        up2 = cv2.resize(img.astype(np.float32), (2 * w2, 2 * h2), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(up2[:cam.height, :cam.width])
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    points = cam.plane_points(cam.rays_at(u, v), spec.y_m)[0]
    return Background(spec, points, full(amb), [full(k) for k in keys], full(alb))

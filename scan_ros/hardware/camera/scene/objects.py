"""The objects of a bench scene and how a camera ray meets each of them.

Every object renders itself into :class:`Layer` s: for the pixels it covers, the distance
along each sub-pixel sample's ray to its first visible surface (``inf`` if none) and the
radiance there. Pixels well inside a uniform part of an object get one sample (its
shading varies slowly); pixels at a silhouette, a notch, the end face, a marker or a
printed edge get all of them. Objects also cast soft shadows onto the background plane.

* :class:`Manipulator`: the notched tube swept along its backbone (the canal surface of
  radius r around the centreline; a flat, hollow end face at the tip), optionally a
  painted dot or a bead. ``open`` notches are real windows through both nested tubes
  (Table I of the paper: cross-axis beams at the +-y walls, disks, the cables inside);
  ``sleeve`` notches sit under a heat-shrink sleeve and only show as shallow grooves.
* :class:`Canal`: any other round thing along a planar curve (a loose cable, a hex key, a
  screwdriver shaft, the base collar), optionally with flat ends.
* :class:`Box`: the holder block. :class:`Patch`: a flat printed card (checkerboard, ruler).

The ray-tube intersection is analytic: the nearest centreline point of the ray's crossing
with the curve's plane is found exactly at each pixel centre (on the dense polyline, the
search seeded by a strip of quads drawn around the curve) and carried to each sub-pixel
sample to first order (the backbone's radius of curvature is >= 8 mm against sample
spacings of a few hundredths of a millimetre); the hit itself solves the quadratic of a ray
against the locally straight axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from scan_ros.hardware.camera.scene.backbone import Backbone, Nearest, Polyline
from scan_ros.hardware.camera.scene.camera import PinholeCamera
from scan_ros.hardware.camera.scene.shading import PAINTS, Lighting, Material, shade
from scan_ros.model import ManipulatorParameters

Y = np.array([0.0, 1.0, 0.0])
CENTRE = np.zeros((1, 2))


@dataclass
class Layer:
    """Samples of one object: ``t``/``rgb`` are (m, k) / (m, k, 3) with k = 1 (one sample
    standing for the whole pixel) or k = all sub-pixel samples."""

    pix: np.ndarray
    t: np.ndarray
    rgb: np.ndarray


def _ramp(x: np.ndarray) -> np.ndarray:
    return np.clip(x + 0.5, 0.0, 1.0)


def _pixel_uv(cam: PinholeCamera, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.divmod(pix, cam.width)
    return u.astype(np.float64), v.astype(np.float64)


def _rays(cam: PinholeCamera, pix: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    u, v = _pixel_uv(cam, pix)
    return cam.rays_at(u[:, None] + offsets[None, :, 0], v[:, None] + offsets[None, :, 1])


def _to_background(light_pos: np.ndarray, points: np.ndarray, y_bg: float) -> np.ndarray:
    mu = (y_bg - light_pos[1]) / (points[..., 1] - light_pos[1])
    return light_pos + mu[..., None] * (points - light_pos)


def strip_labels(cam: PinholeCamera, line: Polyline, half_width_m: float,
                 light_pos: np.ndarray | None = None, y_bg: float = 0.0,
                 end_extension_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pixels near a curve and the coarse sample nearest to what each sees.

    Draws one quad per coarse segment (``half_width_m`` either side of the curve in its
    plane, the end ones longer by ``end_extension_m``) into a label image. With
    ``light_pos`` the quads are first projected from the light onto the background plane
    y = ``y_bg``: the pixels of the curve's shadow region, labelled by the part of the
    curve between them and the light.
    """
    k = line.coarse
    idx = np.arange(0, len(line.points), k)
    if idx[-1] != len(line.points) - 1:
        idx = np.append(idx, len(line.points) - 1)
    a, b = line.points[idx[:-1]], line.points[idx[1:]]
    t = b - a
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.column_stack([t[:, 1], -t[:, 0]])
    ext = 0.6 * np.linalg.norm(b - a, axis=1, keepdims=True) * t
    ext_a, ext_b = ext.copy(), ext.copy()
    ext_a[0] += end_extension_m * t[0]
    ext_b[-1] += end_extension_m * t[-1]
    quads = np.stack([a - ext_a + half_width_m * n, b + ext_b + half_width_m * n,
                      b + ext_b - half_width_m * n, a - ext_a - half_width_m * n], axis=1)
    q3 = np.stack([quads[..., 0], np.full(quads.shape[:2], line.y), quads[..., 1]], axis=-1)
    if light_pos is not None:
        q3 = _to_background(np.asarray(light_pos, float), q3, y_bg)
    px = cam.project(q3.reshape(-1, 3)).reshape(-1, 4, 2)
    labels = np.full((cam.height, cam.width), -1, np.int32)
    lim = 4.0 * (cam.width + cam.height)
    ok = np.all(np.isfinite(px), axis=(1, 2)) & (np.abs(np.nan_to_num(px)).max(axis=(1, 2)) < lim)
    ok &= (px[..., 0].max(axis=1) >= 0) & (px[..., 1].max(axis=1) >= 0)
    ok &= (px[..., 0].min(axis=1) <= cam.width) & (px[..., 1].min(axis=1) <= cam.height)
    fixed = np.round(np.where(ok[:, None, None], px, 0.0) * 4).astype(np.int32)
    for i in np.flatnonzero(ok):
        cv2.fillConvexPoly(labels, fixed[i], int(i), cv2.LINE_8, shift=2)
    flat = labels.ravel()
    pix = np.flatnonzero(flat >= 0)
    return pix, flat[pix] * k


class Caster:
    """Something that shades the background plane from a light."""

    def shadow(self, cam: PinholeCamera, lighting: Lighting, light_index: int,
               points: np.ndarray, y_bg: float) -> tuple[np.ndarray, np.ndarray]:
        """(pixels, occlusion 0-1) of this object's shadow on the background plane, whose
        points (H*W, 3) each pixel sees are ``points``."""
        raise NotImplementedError


class CanalBase(Caster):
    """Shared geometry of tubes of radius ``radius`` around a planar :class:`Polyline`.

    Subclasses set ``line``, ``radius``, ``s_min``/``s_max`` (the arc-length range of the
    solid) and implement :meth:`_surface`.
    """

    line: Polyline
    radius: float
    s_min: float
    s_max: float
    flat_ends: bool = True

    # --- visibility -----------------------------------------------------------------------
    def render(self, cam: PinholeCamera, offsets: np.ndarray, lighting: Lighting,
               light_maps: list[np.ndarray] | None = None) -> list[Layer]:
        """Layers of this object; ``light_maps`` (per light, (H*W,)) says how much of each
        light reaches the plane point a pixel sees (shadows of other objects)."""
        ppm = cam.px_per_m_at(self.line.points3d()[len(self.line.points) // 2])
        pix, hint = strip_labels(cam, self.line, self.radius * 1.05 + 3.0 / ppm,
                                 end_extension_m=self.radius if self.flat_ends else 0.0)
        pix, hint = self._extra_pixels(cam, pix, hint)
        if len(pix) == 0:
            return []
        u, v = _pixel_uv(cam, pix)
        dc = cam.rays_at(u, v)
        p0c, tc = cam.plane_points(dc, self.line.y)
        near = self.line.nearest(p0c[:, [0, 2]], hint)
        fp = tc / cam.fx / np.maximum(np.abs(dc[:, 1]), 0.2)
        lat, s = near.lateral, near.s
        keep = (np.abs(lat) < self.radius * 1.03 + 2.0 * fp) & \
            (s > self.s_min - self.radius - 3 * fp) & (s < self.s_max + self.radius + 3 * fp)
        keep |= self._force_keep(cam, pix)
        simple = keep & (np.abs(lat) < self.radius - 1.5 * fp) & self._uniform(s, fp)
        vis = None if light_maps is None else [m[pix] for m in light_maps]
        layers = []
        for mask, offs in ((simple, CENTRE), (keep & ~simple, offsets)):
            rows = np.flatnonzero(mask)
            if len(rows) == 0:
                continue
            sub = Nearest(lat[rows], s[rows], near.tangent[rows], near.normal[rows])
            geo = _Geometry.of(cam, pix[rows], offs, p0c[rows], sub, self.line.y)
            t, rgb = self._surface(geo, fp[rows], lighting,
                                   None if vis is None else [w[rows] for w in vis])
            hit = np.isfinite(t).any(axis=1)
            if hit.any():
                layers.append(Layer(pix[rows][hit], t[hit], rgb[hit]))
        return layers

    def _extra_pixels(self, cam: PinholeCamera, pix: np.ndarray, hint: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        return pix, hint

    def _force_keep(self, cam: PinholeCamera, pix: np.ndarray) -> np.ndarray:
        return np.zeros(len(pix), bool)

    def _uniform(self, s: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Pixels (by their centre's arc length) where one sample will do."""
        if not self.flat_ends:
            return np.ones(len(s), bool)
        m = 0.3 * self.radius + 2.0 * fp
        return (s > self.s_min + m) & (s < self.s_max - m)

    def _surface(self, geo: _Geometry, fp: np.ndarray, lighting: Lighting,
                 vis: list[np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _end_rows(self, geo: _Geometry, fp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows near the start and near the end of the solid (where end faces may show)."""
        m = self.radius + 3 * fp
        s = geo.s[:, 0]
        return np.flatnonzero(s < self.s_min + m), np.flatnonzero(s > self.s_max - m)

    # --- shadows --------------------------------------------------------------------------
    def occlusion_at(self, points: np.ndarray, lighting: Lighting, light_index: int,
                     hint: np.ndarray | None = None) -> np.ndarray:
        """How much of the light this object blocks at each point (P, 3)."""
        light = lighting.lights[light_index]
        lp = np.asarray(light.position_m, float)
        to_light = lp - points
        dist_light = np.linalg.norm(to_light, axis=1)
        ldir = to_light / dist_light[:, None]
        with np.errstate(divide='ignore', invalid='ignore'):
            mu0 = (self.line.y - points[:, 1]) / ldir[:, 1]
        mu0 = np.nan_to_num(mu0, nan=-1.0, posinf=-1.0, neginf=-1.0)
        q = points + mu0[:, None] * ldir
        near = self.line.nearest(q[:, [0, 2]], hint)
        nu3 = np.column_stack([near.normal[:, 0], np.zeros(len(q)), near.normal[:, 1]])
        ax3 = np.column_stack([near.tangent[:, 0], np.zeros(len(q)), near.tangent[:, 1]])
        l_n = np.einsum('md,md->m', ldir, nu3)
        l_a = np.einsum('md,md->m', ldir, ax3)
        l_y = ldir[:, 1]
        perp = np.sqrt(np.maximum(l_n * l_n + l_y * l_y, 1e-12))
        dist = np.abs(near.lateral) * np.abs(l_y) / perp
        s_close = near.s - l_a * near.lateral * l_n / (perp * perp)
        width = np.maximum(light.radius_m * np.abs(mu0) / np.maximum(dist_light - mu0, 1e-3),
                           2e-5)
        occ = _ramp((self.radius - dist) / width)
        occ *= _ramp((s_close - self.s_min) / width) * _ramp((self.s_max - s_close) / width)
        occ *= self._transmission(s_close, near.lateral)
        return np.where(mu0 > 0, occ, 0.0)

    def _transmission(self, s: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        return np.ones_like(s)

    def shadow(self, cam: PinholeCamera, lighting: Lighting, light_index: int,
               points: np.ndarray, y_bg: float) -> tuple[np.ndarray, np.ndarray]:
        light = lighting.lights[light_index]
        lp = np.asarray(light.position_m, float)
        pts = self.line.points3d()
        if np.any((pts[:, 1] - lp[1]) * (y_bg - lp[1]) <= 0) or \
                np.any(np.abs(pts[:, 1] - lp[1]) >= np.abs(y_bg - lp[1])):
            return np.zeros(0, np.intp), np.zeros(0)   # not between the light and the plane
        on_bg = _to_background(lp, pts, y_bg)
        mag = np.linalg.norm(on_bg - lp, axis=1) / np.linalg.norm(pts - lp, axis=1)
        pen = light.radius_m * np.linalg.norm(on_bg - pts, axis=1) / \
            np.linalg.norm(pts - lp, axis=1)
        ppm = cam.px_per_m_at(on_bg[len(on_bg) // 2])
        half = self.radius * 1.05 + (pen.max() + 3.0 / ppm) / mag.min()
        pix, hint = strip_labels(cam, self.line, half, lp, y_bg)
        if len(pix) == 0:
            return pix, np.zeros(0)
        return pix, self.occlusion_at(points[pix], lighting, light_index, hint)


@dataclass
class _Geometry:
    """Per sample: the ray, where it crosses the curve's plane and what is nearest there."""

    cam: PinholeCamera
    dirs: np.ndarray        # (m, k, 3)
    t_plane: np.ndarray     # (m, k) ray length to the plane
    lateral: np.ndarray     # (m, k) signed offset from the axis, in the plane
    s: np.ndarray           # (m, k) arc length of the foot point
    nu3: np.ndarray         # (m, 3) in-plane normal of the curve
    ax3: np.ndarray         # (m, 3) tangent
    d_nu: np.ndarray        # (m, k) ray direction along the normal
    d_ax: np.ndarray        # (m, k) ... along the tangent
    d_y: np.ndarray         # (m, k) ... out of the plane

    @classmethod
    def of(cls, cam: PinholeCamera, pix: np.ndarray, offsets: np.ndarray, p0c: np.ndarray,
           near: Nearest, y: float) -> _Geometry:
        dirs = _rays(cam, pix, offsets)
        p0, t_plane = cam.plane_points(dirs, y)
        delta = p0[..., [0, 2]] - p0c[:, None, [0, 2]]
        lateral = near.lateral[:, None] + np.einsum('msd,md->ms', delta, near.normal)
        s = near.s[:, None] + np.einsum('msd,md->ms', delta, near.tangent)
        zero = np.zeros(len(p0c))
        nu3 = np.column_stack([near.normal[:, 0], zero, near.normal[:, 1]])
        ax3 = np.column_stack([near.tangent[:, 0], zero, near.tangent[:, 1]])
        return cls(cam, dirs, t_plane, lateral, s, nu3, ax3,
                   np.einsum('msd,md->ms', dirs, nu3), np.einsum('msd,md->ms', dirs, ax3),
                   dirs[..., 1])

    def roots(self, r: float, far: bool) -> tuple[np.ndarray, np.ndarray]:
        """Ray parameter from the plane crossing to the cylinder of radius r (near or far
        side) around the locally straight axis, and whether the ray meets it."""
        a = self.d_nu * self.d_nu + self.d_y * self.d_y
        b = self.lateral * self.d_nu
        c = self.lateral * self.lateral - r * r
        disc = b * b - a * c
        ok = disc >= 0.0
        root = np.sqrt(np.where(ok, disc, 0.0))
        return ((-b + root) if far else (-b - root)) / a, ok

    def normal_at(self, tau: np.ndarray, r: float) -> np.ndarray:
        xi = self.lateral + tau * self.d_nu
        return (xi[..., None] * self.nu3[:, None, :] + (tau * self.d_y)[..., None] * Y) / r


def _flat_end(cam: PinholeCamera, dirs: np.ndarray, centre: np.ndarray, axis: np.ndarray,
              radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Ray length to a disc of ``radius`` at ``centre`` facing along ``axis`` (outward),
    and the distance of the hit from the disc centre; inf where the ray misses it or meets
    its back."""
    o = cam.centre_m
    denom = dirs @ axis
    t = ((centre - o) @ axis) / np.where(denom < -1e-9, denom, -1e-9)
    hit = o + t[..., None] * dirs
    rho = np.linalg.norm(hit - centre, axis=-1)
    ok = (denom < -1e-9) & (rho <= radius) & (t > 0)
    return np.where(ok, t, np.inf), rho


def _broadcast_vis(vis: list[np.ndarray] | None, shape: tuple, sel: np.ndarray
                   ) -> list[np.ndarray] | None:
    if vis is None:
        return None
    return [np.broadcast_to(v[:, None], shape)[sel] for v in vis]


@dataclass
class Canal(CanalBase):
    """A round object of one material along a planar curve (cable, tool, collar)."""

    line: Polyline
    radius: float
    material: Material
    flat_ends: bool = True
    hole_radius: float = 0.0        # a hole in the end faces (the collar around the tube)
    s_min: float = field(init=False)
    s_max: float = field(init=False)

    def __post_init__(self) -> None:
        self.s_min, self.s_max = float(self.line.s[0]), float(self.line.s[-1])

    def _surface(self, geo: _Geometry, fp: np.ndarray, lighting: Lighting,
                 vis: list[np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        tau, ok = geo.roots(self.radius, far=False)
        s_hit = geo.s + tau * geo.d_ax
        ok &= (s_hit >= self.s_min) & (s_hit <= self.s_max)
        t = np.where(ok, geo.t_plane + tau, np.inf)
        normal = geo.normal_at(tau, self.radius)
        if self.flat_ends:
            pts3 = self.line.points3d()
            for rows, end, sign in zip(self._end_rows(geo, fp), (0, -1), (-1.0, 1.0),
                                       strict=True):
                if len(rows) == 0:
                    continue
                tan = self.line.tangents[end]
                ax = sign * np.array([tan[0], 0.0, tan[1]])
                te, rho = _flat_end(geo.cam, geo.dirs[rows], pts3[end], ax, self.radius)
                te = np.where(rho >= self.hole_radius, te, np.inf)
                closer = te < t[rows]
                t[rows] = np.where(closer, te, t[rows])
                normal[rows] = np.where(closer[..., None], ax, normal[rows])
        rgb = np.zeros(t.shape + (3,))
        found = np.isfinite(t)
        if found.any():
            pts = geo.cam.centre_m + t[found][:, None] * geo.dirs[found]
            rgb[found] = shade(normal[found], -geo.dirs[found], pts,
                               np.asarray(self.material.albedo), self.material, lighting,
                               _broadcast_vis(vis, t.shape, found))
        return t, rgb


@dataclass
class Marker:
    """A painted dot (on the tube's camera-facing side) or a bead (sphere on the axis).

    ``offset_m`` is the centre's arc length from the tip along the axis (negative = behind
    the tip, as ``TrackerConfig.marker_offset_m``); ``diameter_m`` the dot's diameter on
    the surface or the bead's diameter.
    """

    kind: str            # 'dot' | 'bead'
    colour: str
    diameter_m: float
    offset_m: float

    @property
    def material(self) -> Material:
        if self.kind == 'bead':
            return Material(PAINTS[self.colour], 0.6, 80.0, 0.05)
        return Material(PAINTS[self.colour], 0.12, 12.0, 0.04)


CABLE_WIRE = Material((0.25, 0.25, 0.25), 0.5, 30.0, 0.3, True, (0.5, 0.5, 0.5))


class Manipulator(CanalBase):
    """The SCAN manipulator along one backbone, in one tube material."""

    flat_ends = True

    def __init__(self, backbone: Backbone, params: ManipulatorParameters, material: Material,
                 notches: str, marker: Marker | None = None, view_dir: np.ndarray | None = None
                 ) -> None:
        self.backbone = backbone
        self.line = backbone.line
        outer, inner = params.tubes[0], params.tubes[1]
        self.radius = outer.outer_radius_m
        self.params = params
        self.material = material
        self.notches = notches
        self.marker = marker
        self.s_min = float(self.line.s[0])
        self.s_max = backbone.length
        self.hole_radius = inner.inner_radius_m
        self.cable_radius = params.cable_radius_m
        self.cable_half_width = 5e-5
        self.beams = []
        for tube in (outer, inner):
            half = tube.beam_thickness_m / (2.0 * np.cos(tube.tilt_rad))
            self.beams.append((tube.beam_offset_m, half))
        tip = backbone.tip
        self.tip3 = np.array([tip[0], 0.0, tip[1]])
        self.tip_axis3 = np.array([backbone.tip_tangent[0], 0.0, backbone.tip_tangent[1]])
        self.dot_normal = None
        self.marker_centre3 = None
        if marker is not None:
            centre = self.marker_axis_point()
            self.marker_centre3 = np.array([centre[0], 0.0, centre[1]])
            if marker.kind == 'dot':
                look = -(np.asarray(view_dir, float) if view_dir is not None else Y)
                t = backbone.line.tangent_at(backbone.length + marker.offset_m)
                ax = np.array([t[0], 0.0, t[1]])
                n = look - np.dot(look, ax) * ax
                self.dot_normal = n / np.linalg.norm(n)
                self.marker_centre3 = self.marker_centre3 + self.radius * self.dot_normal

    # --- geometry helpers ---------------------------------------------------------------
    def marker_axis_point(self) -> np.ndarray:
        """(x, z) of the marker centre on the axis (past the tip the axis runs straight)."""
        m = self.marker
        if m.offset_m > 0:
            return self.backbone.tip + m.offset_m * self.backbone.tip_tangent
        return self.line.at([self.backbone.length + m.offset_m])[0]

    def _section(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where in a flexible part each arc length is: (inside a notch window zone, f 0-1)."""
        fs, fe = self.backbone.flex_start, self.backbone.flex_end
        k = np.clip(np.searchsorted(fs, s, side='right') - 1, 0, len(fs) - 1)
        f = (s - fs[k]) / (fe[k] - fs[k])
        return (f > 0.04) & (f < 0.96) & (s >= fs[0]), f

    def _solid(self, s: np.ndarray, xi: np.ndarray, tube: int) -> np.ndarray:
        """Is there wall at arc length s, lateral position xi (the hit's signed offset in the
        bending plane) on tube 0 (outer) or 1 (inner)?"""
        window, f = self._section(s)
        w, half = self.beams[tube]
        c1 = -w + 2.0 * w * f
        on_beam = (np.abs(xi - c1) < half) | (np.abs(xi + c1) < half)
        return ~window | on_beam

    def _transmission(self, s: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        if self.notches != 'open':
            return np.ones_like(s)
        through = ~self._solid(s, lateral, 0) & ~self._solid(s, lateral, 1)
        return np.where(through, 0.12, 1.0)

    def _uniform(self, s: np.ndarray, fp: np.ndarray) -> np.ndarray:
        m = 0.3 * self.radius + 2.0 * fp
        ok = (s > self.s_min + m) & (s < self.s_max - m)
        fs, fe = self.backbone.flex_start, self.backbone.flex_end
        k = np.clip(np.searchsorted(fs, s, side='right') - 1, 0, len(fs) - 1)
        span = fe[k] - fs[k]
        lo, hi = fs[k] + 0.04 * span, fe[k] - 0.04 * span
        if self.notches == 'open':
            in_flex = (s > lo - m) & (s < hi + m) & (s > fs[0] - m)
            ok &= ~in_flex
        else:   # groove edges (a shading step only: a narrower margin)
            mg = 0.1 * self.radius + 1.5 * fp
            ok &= (np.abs(s - lo) > mg) & (np.abs(s - hi) > mg)
            nxt = np.clip(k + 1, 0, len(fs) - 1)
            ok &= np.abs(s - (fs[nxt] + 0.04 * (fe[nxt] - fs[nxt]))) > mg
        if self.marker is not None:
            s_m = self.backbone.length + self.marker.offset_m
            ok &= np.abs(s - s_m) > self.marker.diameter_m / 2 + m
        return ok

    def _bead_disc(self, cam: PinholeCamera) -> tuple[np.ndarray, float] | None:
        if self.marker is None or self.marker.kind != 'bead':
            return None
        c = cam.project(self.marker_centre3.reshape(1, 3))[0]
        r_px = self.marker.diameter_m / 2 * cam.px_per_m_at(self.marker_centre3) * 1.05 + 3
        return c, r_px

    def _extra_pixels(self, cam: PinholeCamera, pix: np.ndarray, hint: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        disc = self._bead_disc(cam)
        if disc is None:
            return pix, hint
        (cu, cv), r = disc
        u0, u1 = int(max(0, np.floor(cu - r))), int(min(cam.width - 1, np.ceil(cu + r)))
        v0, v1 = int(max(0, np.floor(cv - r))), int(min(cam.height - 1, np.ceil(cv + r)))
        if u1 < u0 or v1 < v0:
            return pix, hint
        vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
        inside = (uu - cu) ** 2 + (vv - cv) ** 2 <= r * r
        extra = (vv[inside] * cam.width + uu[inside]).ravel()
        extra = np.setdiff1d(extra, pix)
        last = (len(self.line.points) - 2) // self.line.coarse * self.line.coarse
        return np.concatenate([pix, extra]), np.concatenate([hint, np.full(len(extra), last)])

    def _force_keep(self, cam: PinholeCamera, pix: np.ndarray) -> np.ndarray:
        disc = self._bead_disc(cam)
        if disc is None:
            return np.zeros(len(pix), bool)
        u, v = _pixel_uv(cam, pix)
        return (u - disc[0][0]) ** 2 + (v - disc[0][1]) ** 2 <= disc[1] ** 2

    # --- rendering ----------------------------------------------------------------------
    def _surface(self, geo: _Geometry, fp: np.ndarray, lighting: Lighting,
                 vis: list[np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        shape = geo.lateral.shape
        t = np.full(shape, np.inf)
        layer_of = np.full(shape, -1, np.int8)   # 0 outer near, 1-3 inner, 4 cable, 5 face
        tau_at = np.zeros(shape)
        r_at = np.ones(shape)
        outer, inner = self.params.tubes
        if self.notches == 'open':
            layers = ((outer.outer_radius_m, False, 0), (inner.outer_radius_m, False, 1), None,
                      (inner.inner_radius_m, True, 1), (outer.inner_radius_m, True, 0))
        else:
            layers = ((outer.outer_radius_m, False, 0),)
        todo = np.ones(shape, bool)
        for index, layer in enumerate(layers):
            if layer is None:   # the cables, in the bending plane, seen through the windows
                window, _ = self._section(geo.s)
                lat = np.abs(geo.lateral)
                cable = todo & window & (np.abs(lat - self.cable_radius) < self.cable_half_width)
                t[cable] = geo.t_plane[cable]
                layer_of[cable] = 4
                todo &= ~cable
                continue
            r, far, tube = layer
            tau, ok = geo.roots(r, far)
            s_hit = geo.s + tau * geo.d_ax
            ok &= (s_hit >= self.s_min) & (s_hit <= self.s_max) & todo
            if self.notches == 'open':
                ok[ok] = self._solid(s_hit[ok], (geo.lateral + tau * geo.d_nu)[ok], tube)
            t[ok] = geo.t_plane[ok] + tau[ok]
            tau_at[ok] = tau[ok]
            r_at[ok] = r
            layer_of[ok] = min(index, 3)
            todo &= ~ok
        normal = geo.normal_at(tau_at, 1.0) / r_at[..., None]
        normal[layer_of >= 3] *= -1.0                       # far walls, seen from inside
        normal[layer_of == 4] = -geo.dirs[layer_of == 4]
        s_at = geo.s + tau_at * geo.d_ax
        bore = np.zeros(shape, bool)
        _, end_rows = self._end_rows(geo, fp)
        if len(end_rows):
            # the tip's end face: an annulus (the walls of the last disk) around a dark bore
            te, rho = _flat_end(geo.cam, geo.dirs[end_rows], self.tip3, self.tip_axis3,
                                self.radius)
            face = te < t[end_rows]
            t[end_rows] = np.where(face, te, t[end_rows])
            normal[end_rows] = np.where(face[..., None], self.tip_axis3, normal[end_rows])
            layer_of[end_rows] = np.where(face, 5, layer_of[end_rows])
            bore[end_rows] = face & (rho < self.hole_radius)
        bead = np.zeros(shape, bool)
        if self.marker is not None and self.marker.kind == 'bead':
            c = self.marker_centre3
            oc = geo.cam.centre_m - c
            rb = self.marker.diameter_m / 2
            b = geo.dirs @ oc
            disc = b * b - (oc @ oc - rb * rb)
            tb = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
            bead = tb < t
            t = np.where(bead, tb, t)
            hitp = geo.cam.centre_m + np.where(bead, tb, 0.0)[..., None] * geo.dirs
            normal = np.where(bead[..., None], (hitp - c) / rb, normal)
        return t, self._colour(geo, t, normal, layer_of, s_at, bore, bead, lighting, vis)

    def _colour(self, geo: _Geometry, t: np.ndarray, normal: np.ndarray, layer_of: np.ndarray,
                s_at: np.ndarray, bore: np.ndarray, bead: np.ndarray, lighting: Lighting,
                vis: list[np.ndarray] | None) -> np.ndarray:
        shape = t.shape
        rgb = np.zeros(shape + (3,), np.float32)
        idx = np.flatnonzero(np.isfinite(t).ravel())
        if len(idx) == 0:
            return rgb
        rows = idx // shape[1]
        dirs = geo.dirs.reshape(-1, 3)[idx]
        nrm = normal.reshape(-1, 3)[idx]
        pts = geo.cam.centre_m + t.ravel()[idx][:, None] * dirs
        layer = layer_of.ravel()[idx]
        s_hit = s_at.ravel()[idx]
        mat = self.material
        albedo = np.broadcast_to(np.asarray(mat.albedo, np.float32), (len(idx), 3)).copy()
        spec_scale = np.ones(len(idx), np.float32)
        inside = (layer >= 1) & (layer <= 3)
        paint = np.zeros(len(idx), bool)
        if self.notches == 'sleeve':
            groove = self._section(s_hit)[0] & (layer == 0)
            albedo[groove] *= 0.8
            spec_scale[groove] = 0.55
        if self.marker is not None and self.marker.kind == 'dot':
            ds = s_hit - (self.backbone.length + self.marker.offset_m)
            arc = self.radius * np.arccos(np.clip(nrm @ self.dot_normal, -1.0, 1.0))
            paint = (layer == 0) & (ds * ds + arc * arc < (self.marker.diameter_m / 2) ** 2)
        is_bead = bead.ravel()[idx]
        is_bore = bore.ravel()[idx]
        wire = layer == 4
        body = ~paint & ~is_bead & ~is_bore & ~wire
        out = np.zeros((len(idx), 3), np.float32)
        for sel, material in ((body, mat), (paint | is_bead, None), (wire, CABLE_WIRE)):
            if not sel.any():
                continue
            material = material or self.marker.material
            v = None if vis is None else [w[rows[sel]] for w in vis]
            if v is not None and material is mat:
                v = [np.where(inside[sel], 0.35 * w, w) for w in v]
            alb = albedo[sel] if material is mat else np.asarray(material.albedo, np.float32)
            out[sel] = shade(nrm[sel], -dirs[sel], pts[sel], alb, material, lighting, v,
                             spec_scale[sel] if material is mat else 1.0)
        out[body & inside] *= 0.7
        out[wire] *= 0.5
        out[is_bore] = 0.004 * lighting.ambient / 0.15
        rgb.reshape(-1, 3)[idx] = out
        return rgb

    def shadow(self, cam: PinholeCamera, lighting: Lighting, light_index: int,
               points: np.ndarray, y_bg: float) -> tuple[np.ndarray, np.ndarray]:
        pix, occ = super().shadow(cam, lighting, light_index, points, y_bg)
        if self.marker is None or self.marker.kind != 'bead' or len(pix) == 0:
            return pix, occ
        light = lighting.lights[light_index]
        lp = np.asarray(light.position_m, float)
        b = points[pix]
        ldir = lp - b
        ldir /= np.linalg.norm(ldir, axis=1, keepdims=True)
        rel = self.marker_centre3 - b
        dist = np.linalg.norm(np.cross(rel, ldir), axis=1)
        along = np.einsum('md,md->m', rel, ldir)
        width = np.maximum(light.radius_m * along / np.linalg.norm(lp - self.marker_centre3),
                           2e-5)
        bead = _ramp((self.marker.diameter_m / 2 - dist) / width) * (along > 0)
        return pix, np.maximum(occ, bead)


@dataclass
class _Flat:
    """Helpers of flat-faced objects: one centre sample, full samples at their edges."""

    def render(self, cam: PinholeCamera, offsets: np.ndarray, lighting: Lighting,
               light_maps: list[np.ndarray] | None = None) -> list[Layer]:
        pix = self.band(cam)
        if len(pix) == 0:
            return []
        t1, rgb1, ident = self._hits(cam, _rays(cam, pix, CENTRE), lighting)
        img = np.full(cam.width * cam.height, -1.0, np.float32)
        img[pix] = np.where(np.isfinite(t1[:, 0]), ident[:, 0], -1.0)
        img = img.reshape(cam.height, cam.width)
        k = np.ones((3, 3), np.uint8)
        edge = (cv2.dilate(img, k) != cv2.erode(img, k)).ravel()[pix]
        layers = []
        inner = ~edge & np.isfinite(t1[:, 0])
        if inner.any():
            layers.append(Layer(pix[inner], t1[inner], rgb1[inner]))
        if edge.any():
            t, rgb, _ = self._hits(cam, _rays(cam, pix[edge], offsets), lighting)
            hit = np.isfinite(t).any(axis=1)
            layers.append(Layer(pix[edge][hit], t[hit], rgb[hit]))
        return layers


@dataclass
class Box(_Flat, Caster):
    """An axis-aligned block (the holder), ``low``/``high`` corners in scan_base [m]."""

    low: np.ndarray
    high: np.ndarray
    material: Material
    texture: str = 'brushed'        # 'brushed' (aluminium) | 'layers' (3D-printed) | 'plain'

    def band(self, cam: PinholeCamera) -> np.ndarray:
        return _hull_band(cam, self._corners())

    def _corners(self) -> np.ndarray:
        lo, hi = np.asarray(self.low, float), np.asarray(self.high, float)
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                         for z in (lo[2], hi[2])])

    def _hits(self, cam: PinholeCamera, d: np.ndarray, lighting: Lighting
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = cam.centre_m
        with np.errstate(divide='ignore'):
            inv = 1.0 / d
        t0 = (np.asarray(self.low) - o) * inv
        t1 = (np.asarray(self.high) - o) * inv
        tmin = np.minimum(t0, t1)
        tmax = np.maximum(t0, t1)
        t_in = tmin.max(axis=-1)
        t_out = tmax.min(axis=-1)
        ok = (t_in <= t_out) & (t_in > 0)
        t = np.where(ok, t_in, np.inf)
        face = np.argmax(tmin, axis=-1)
        normal = np.zeros(d.shape)
        sign = -np.sign(np.take_along_axis(d, face[..., None], axis=-1))[..., 0]
        for k in range(3):
            normal[..., k] = np.where(face == k, sign, 0.0)
        rgb = np.zeros(d.shape)
        if ok.any():
            pts = o + t[ok][:, None] * d[ok]
            albedo = np.broadcast_to(np.asarray(self.material.albedo), pts.shape).copy()
            if self.texture == 'brushed':
                albedo *= (1.0 + 0.06 * np.sin(pts[:, 2] * 2.1e4 + 3 * np.sin(pts[:, 0] * 900))
                           * np.sin(pts[:, 2] * 5.3e3))[:, None]
            elif self.texture == 'layers':
                albedo *= (1.0 + 0.12 * np.sin(pts[:, 2] * 2 * np.pi / 2e-4))[:, None]
            rgb[ok] = shade(normal[ok], -d[ok], pts, albedo, self.material, lighting)
        return t, rgb, (face * 2 + (sign > 0)).astype(np.float32)

    def shadow(self, cam: PinholeCamera, lighting: Lighting, light_index: int,
               points: np.ndarray, y_bg: float) -> tuple[np.ndarray, np.ndarray]:
        return polygon_shadow(cam, lighting, light_index, y_bg, self._corners())


def sample(texture: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) of a texture at texel coordinates (N,)."""
    n = len(x)
    width = 1024
    rows = max(1, -(-n // width))
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(texture, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * width, -1)[:n]


def _hull_band(cam: PinholeCamera, corners: np.ndarray) -> np.ndarray:
    px = cam.project(corners)
    mask = np.zeros((cam.height, cam.width), np.uint8)
    lim = 4.0 * (cam.width + cam.height)
    px = np.clip(px, -lim, lim)
    hull = cv2.convexHull(np.round(px).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1)
    mask = cv2.dilate(mask, np.ones((5, 5), np.uint8))
    return np.flatnonzero(mask)


def polygon_shadow(cam: PinholeCamera, lighting: Lighting, light_index: int, y_bg: float,
                   corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Soft shadow of a convex solid given by its corners, on the background plane."""
    light = lighting.lights[light_index]
    lp = np.asarray(light.position_m, float)
    if np.any((corners[:, 1] - lp[1]) * (y_bg - lp[1]) <= 0):
        return np.zeros(0, np.intp), np.zeros(0)
    on_bg = _to_background(lp, corners, y_bg)
    px = cam.project(on_bg)
    lim = 4.0 * (cam.width + cam.height)
    if not np.all(np.isfinite(px)):
        return np.zeros(0, np.intp), np.zeros(0)
    occ = np.zeros((cam.height, cam.width), np.float32)
    hull = cv2.convexHull(np.round(np.clip(px, -lim, lim) * 16).astype(np.int32))
    cv2.fillConvexPoly(occ, hull, 1.0, lineType=cv2.LINE_AA, shift=4)
    pen = light.radius_m * np.abs(y_bg - corners[:, 1]).mean() / \
        np.abs(corners[:, 1] - lp[1]).mean()
    sigma = max(0.5, pen * cam.px_per_m_at(on_bg.mean(axis=0)) / 2.0)
    occ = cv2.GaussianBlur(occ, (0, 0), sigma).ravel()
    pix = np.flatnonzero(occ > 1e-4)
    return pix, occ[pix]


@dataclass
class Patch(_Flat):
    """A flat printed card: ``origin`` corner, unit ``axes`` (u, v) along its sides, size
    [m], a texture (H, W, 3) in linear RGB covering it (row 0 along u at v = 0), filtered
    to the pixel size by the caller; matte paper with a faint sheen."""

    origin: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    size: tuple[float, float]
    texture: np.ndarray
    material: Material = Material((1.0, 1.0, 1.0), 0.08, 8.0, 0.04)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u_axis, self.v_axis)
        return n / np.linalg.norm(n)

    def corners(self) -> np.ndarray:
        o, u, v = np.asarray(self.origin, float), np.asarray(self.u_axis), np.asarray(self.v_axis)
        su, sv = self.size
        return np.array([o, o + su * u, o + su * u + sv * v, o + sv * v])

    def band(self, cam: PinholeCamera) -> np.ndarray:
        return _hull_band(cam, self.corners())

    def _hits(self, cam: PinholeCamera, d: np.ndarray, lighting: Lighting
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = cam.centre_m
        n = self.normal
        if np.dot(n, o - self.origin) < 0:
            n = -n
        denom = d @ n
        t = ((np.asarray(self.origin) - o) @ n) / np.where(np.abs(denom) < 1e-12, -1e-12, denom)
        hitp = o + t[..., None] * d
        rel = hitp - self.origin
        a = rel @ self.u_axis
        b = rel @ self.v_axis
        su, sv = self.size
        ok = (a >= 0) & (a <= su) & (b >= 0) & (b <= sv) & (t > 0) & (denom < 0)
        t = np.where(ok, t, np.inf)
        rgb = np.zeros(d.shape)
        if ok.any():
            h, w = self.texture.shape[:2]
            alb = sample(self.texture, a[ok] / su * w - 0.5, b[ok] / sv * h - 0.5)
            rgb[ok] = shade(np.broadcast_to(n, alb.shape), -d[ok], hitp[ok], alb.astype(float),
                            self.material, lighting)
        return t, rgb, np.zeros(t.shape, np.float32)

    def shadow(self, cam: PinholeCamera, lighting: Lighting, light_index: int,
               points: np.ndarray, y_bg: float) -> tuple[np.ndarray, np.ndarray]:
        c = self.corners()
        return polygon_shadow(cam, lighting, light_index, y_bg,
                              np.vstack([c, c + 1e-3 * self.normal]))

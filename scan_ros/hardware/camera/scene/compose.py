"""Putting a scene together: visibility per sub-pixel sample, shadows, and the sensor.

A :class:`Stage` holds what stays put during a bench session (camera, lights, background,
holder, cables, tools, rulers) and renders them once; :meth:`Stage.radiance` adds the
moving manipulator. Each pixel covered by an object is sampled at ``samples`` sub-pixel
positions (a rank-1 Fibonacci lattice: every row and column of the pixel is hit once, so a
straight edge is resolved to 1/samples of a pixel in any direction); each sample sees the
nearest surface along its ray, or the background. Motion blur gives the samples of a pixel
different times across the exposure (the manipulator drawn at ``len(poses)`` poses), so
blur comes from the motion itself, shadow and all.
"""

from __future__ import annotations

import numpy as np

from scan_ros.hardware.camera.scene.background import Background, BackgroundSpec, build
from scan_ros.hardware.camera.scene.camera import PinholeCamera
from scan_ros.hardware.camera.scene.objects import CanalBase, Layer
from scan_ros.hardware.camera.scene.shading import Lighting

FIBONACCI = {5: 3, 8: 5, 13: 8, 21: 13, 34: 21}


def sample_offsets(count: int) -> np.ndarray:
    """(count, 2) sub-pixel offsets in [-0.5, 0.5)^2 (Fibonacci lattice when possible)."""
    g = FIBONACCI.get(count, max(1, int(round(count * 0.618))))
    i = np.arange(count)
    return np.column_stack([(i + 0.5) / count - 0.5, ((i * g) % count + 0.5) / count - 0.5])


class Stage:
    """The static part of a set-up, rendered once."""

    def __init__(self, cam: PinholeCamera, lighting: Lighting, background: BackgroundSpec,
                 statics: list, samples: int = 8, built: Background | None = None) -> None:
        self.cam = cam
        self.lighting = lighting
        self.offsets = sample_offsets(samples)
        self.background: Background = built or build(background, cam, lighting)
        self.y_bg = background.y_m
        self.statics = statics
        self.casters = [o for o in statics if isinstance(o, CanalBase)]
        self.points = self.background.points.reshape(-1, 3)
        occ = []
        for k in range(len(lighting.lights)):
            free = np.ones(cam.width * cam.height, np.float32)
            for obj in statics:
                pix, o = obj.shadow(cam, lighting, k, self.points, self.y_bg)
                free[pix] *= 1.0 - o
            occ.append((1.0 - free).reshape(cam.height, cam.width))
        self.static_occlusion = occ
        # how much light reaches the bending plane past the static things in front of it
        self.light_maps = None
        front = [o for o in self.casters if o.line.y < 0.0]
        if front:
            d = cam.rays_at(*np.meshgrid(np.arange(cam.width, dtype=float),
                                         np.arange(cam.height, dtype=float)))
            plane0 = cam.plane_points(d, 0.0)[0].reshape(-1, 3)
            self.light_maps = []
            for k in range(len(lighting.lights)):
                free = np.ones(cam.width * cam.height)
                for obj in front:
                    pix, o = obj.shadow(cam, lighting, k, plane0, 0.0)
                    free[pix] *= 1.0 - o
                self.light_maps.append(free)
        self.static_bg = self.background.lit(occ)
        all_cols = np.arange(len(self.offsets))
        self.static_layers = [(layer, all_cols) for obj in statics
                              for layer in obj.render(cam, self.offsets, lighting)]

    # --- a frame ------------------------------------------------------------------------
    def radiance(self, poses: list[list]) -> np.ndarray:
        """Linear RGB (H, W, 3) with the moving objects of each pose across the exposure
        (one pose: no motion blur)."""
        cam = self.cam
        n_pose = len(poses)
        s_count = len(self.offsets)
        n_light = len(self.lighting.lights)
        # shadows of the moving objects, averaged over the exposure
        bg = self.static_bg.reshape(-1, 3).copy()
        for k in range(n_light):
            dyn = np.zeros(cam.width * cam.height, np.float32)
            for objects in poses:
                free = None
                for obj in objects:
                    pix, occ = obj.shadow(cam, self.lighting, k, self.points, self.y_bg)
                    if len(pix):
                        if free is None:
                            free = np.ones(cam.width * cam.height, np.float32)
                        free[pix] *= 1.0 - occ
                if free is not None:
                    dyn += (1.0 - free) / n_pose
            hit = np.flatnonzero(dyn > 0)
            if len(hit):
                key = self.background.keys[k].reshape(-1, 3)[hit]
                free_static = 1.0 - self.static_occlusion[k].ravel()[hit]
                bg[hit] -= key * (free_static * dyn[hit])[:, None]
        # visibility per sub-pixel sample
        layers = list(self.static_layers)
        for p, objects in enumerate(poses):
            cols = np.arange(p, s_count, n_pose)
            for obj in objects:
                layers += [(layer, cols) for layer in
                           obj.render(cam, self.offsets[cols], self.lighting, self.light_maps)]
        if not layers:
            return bg.reshape(cam.height, cam.width, 3)
        all_pix = np.concatenate([layer.pix for layer, _ in layers])
        union, counts = np.unique(all_pix, return_counts=True)
        # pixels only one object covers with a single sample: no depth test needed
        alone = np.zeros(cam.width * cam.height, bool)
        alone[union[counts == 1]] = True
        rest = []
        for layer, cols in layers:
            if layer.t.shape[1] == 1 and len(cols) == s_count:
                solo = alone[layer.pix]
                if solo.any():
                    hit = solo & np.isfinite(layer.t[:, 0])
                    bg[layer.pix[hit]] = layer.rgb[hit, 0]
                    if solo.all():
                        continue
                    layer = Layer(layer.pix[~solo], layer.t[~solo], layer.rgb[~solo])
            rest.append((layer, cols))
        layers = rest
        if not layers:
            return bg.reshape(cam.height, cam.width, 3)
        union = np.unique(np.concatenate([layer.pix for layer, _ in layers]))
        depth = np.full((len(union), s_count), np.inf)
        colour = np.repeat(bg[union][:, None, :], s_count, axis=1)
        for layer, cols in layers:
            rows = np.searchsorted(union, layer.pix)
            t = np.broadcast_to(layer.t, (len(rows), len(cols)))
            rgb = np.broadcast_to(layer.rgb, (len(rows), len(cols), 3))
            cur = depth[rows[:, None], cols[None, :]]
            r_idx, c_idx = np.nonzero(t < cur)
            depth[rows[r_idx], cols[c_idx]] = t[r_idx, c_idx]
            colour[rows[r_idx], cols[c_idx]] = rgb[r_idx, c_idx]
        bg[union] = colour.mean(axis=1)
        return bg.reshape(cam.height, cam.width, 3)

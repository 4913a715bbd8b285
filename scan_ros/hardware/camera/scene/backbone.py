"""Planar centrelines: the manipulator's backbone from a model shape, cables, tools.

A :class:`Polyline` is a densely sampled curve in a plane parallel to the bending plane
(y = const), in (x, z) metres, with its arc length; :meth:`Polyline.nearest` finds the
nearest curve point of many query points. :func:`backbone_from_shape` sweeps the
manipulator's centreline through the joint frames of a :class:`~scan_ros.model.Shape`:
each section is a flexible backbone (a cubic Hermite arc between the top of one disk and
the bottom of the next, matching both frames' positions and tangents) followed by the rigid
disk (straight along its frame's axis), and below the base point the rigid 5 mm robot base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scan_ros.model import ManipulatorParameters, Shape


def _cumulative(points: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


@dataclass
class Nearest:
    """Nearest-point data of query points."""

    lateral: np.ndarray    # signed distance along the curve's normal (+ = right of travel)
    s: np.ndarray          # arc length of the foot point (extended linearly past the ends)
    tangent: np.ndarray    # (..., 2) unit tangent at the foot point
    normal: np.ndarray     # (..., 2) unit normal (tangent turned clockwise)


class Polyline:
    """A curve in the plane y = ``y_m``: (N, 2) samples (x, z) [m] and arc length ``s``."""

    def __init__(self, points_xz: np.ndarray, y_m: float = 0.0, s0: float = 0.0,
                 coarse: int = 4) -> None:
        self.points = np.asarray(points_xz, dtype=np.float64).reshape(-1, 2)
        self.y = float(y_m)
        self.s = _cumulative(self.points) + s0
        d = np.diff(self.points, axis=0)
        self.seg_len = np.linalg.norm(d, axis=1)
        self.tangents = d / self.seg_len[:, None]
        self.normals = np.column_stack([self.tangents[:, 1], -self.tangents[:, 0]])
        self.coarse = max(1, int(coarse))

    @property
    def length(self) -> float:
        return float(self.s[-1] - self.s[0])

    def points3d(self) -> np.ndarray:
        return np.column_stack([self.points[:, 0], np.full(len(self.points), self.y),
                                self.points[:, 1]])

    def at(self, s: np.ndarray) -> np.ndarray:
        """(k, 2) curve points at arc lengths ``s`` (clamped to the curve)."""
        s = np.clip(np.asarray(s, float), self.s[0], self.s[-1])
        return np.column_stack([np.interp(s, self.s, self.points[:, 0]),
                                np.interp(s, self.s, self.points[:, 1])])

    def tangent_at(self, s: float) -> np.ndarray:
        i = int(np.clip(np.searchsorted(self.s, s) - 1, 0, len(self.tangents) - 1))
        return self.tangents[i].copy()

    def nearest(self, q: np.ndarray, hint: np.ndarray | None = None, chunk: int = 8192
                ) -> Nearest:
        """Nearest curve point of each query (M, 2): a coarse search over every
        ``coarse``-th sample (or ``hint``, a sample index near the answer), then the exact
        foot point on the segments around it. Past either end the curve continues straight
        (so a flat end can be cut off by ``s``)."""
        q = np.asarray(q, np.float64).reshape(-1, 2)
        n_seg = len(self.tangents)
        k = self.coarse
        if hint is None:
            coarse = self.points[::k]
            start_idx = np.empty(len(q), np.intp)
            for start in range(0, len(q), chunk):
                block = q[start:start + chunk]
                d2 = ((block[:, None, :] - coarse[None, :, :]) ** 2).sum(axis=2)
                start_idx[start:start + chunk] = np.argmin(d2, axis=1) * k
            offsets = np.arange(-k - 1, k + 1)
        else:   # the start of the coarse segment the query is next to
            start_idx = np.asarray(hint, np.intp)
            offsets = np.arange(-2, k + 2)
        seg = np.clip(start_idx[:, None] + offsets[None, :], 0, n_seg - 1)
        a = self.points[seg]
        t = self.tangents[seg]
        rel = q[:, None, :] - a
        tau = np.einsum('mkd,mkd->mk', rel, t)
        lo = np.where(seg == 0, -np.inf, 0.0)
        hi = np.where(seg == n_seg - 1, np.inf, self.seg_len[seg])
        tau = np.clip(tau, lo, hi)
        foot = a + tau[..., None] * t
        d2 = ((q[:, None, :] - foot) ** 2).sum(axis=2)
        pick = np.argmin(d2, axis=1)
        rows = np.arange(len(q))
        j = seg[rows, pick]
        tau_j = tau[rows, pick]
        foot_j = foot[rows, pick]
        tan = self.tangents[j]
        nor = self.normals[j]
        lateral = np.einsum('md,md->m', q - foot_j, nor)
        return Nearest(lateral, self.s[j] + tau_j, tan, nor)


@dataclass
class Backbone:
    """The manipulator's centreline: ``line`` from the holder (s < 0) through the base
    point (s = 0) to the tip (s = ``length``), and where its flexible parts are."""

    line: Polyline
    length: float                   # base point to tip [m]
    flex_start: np.ndarray          # (n,) arc length where each flexible backbone starts
    flex_end: np.ndarray            # (n,) ... and ends (the disk above it starts)
    tip_tangent: np.ndarray         # (2,) unit axis direction at the tip
    layout: tuple[int, int, int]    # samples of the base, of each flexible part, of each disk

    @property
    def tip(self) -> np.ndarray:
        return self.line.at([self.length])[0]

    def truth_polyline(self, step_m: float = 2.5e-4) -> np.ndarray:
        """(k, 2) backbone points from the base point to the tip, about ``step_m`` apart."""
        n = max(2, int(round(self.length / step_m)) + 1)
        return self.line.at(np.linspace(0.0, self.length, n))

    def evenly(self, count: int) -> np.ndarray:
        return self.line.at(np.linspace(0.0, self.length, count))

    def interpolated(self, other: Backbone, weight: float) -> Backbone:
        """A pose between two backbones of the same sampling (for motion blur)."""
        pts = (1.0 - weight) * self.line.points + weight * other.line.points
        return _backbone_from_points(pts, len(self.flex_start), self.layout)


def _hermite(p0: np.ndarray, t0: np.ndarray, p1: np.ndarray, t1: np.ndarray, n: int
             ) -> np.ndarray:
    chord = float(np.linalg.norm(p1 - p0))
    cosang = float(np.clip(np.dot(t0, t1), -1.0, 1.0))
    half = 0.5 * np.arccos(cosang)
    scale = chord * (half / np.sin(half) if half > 1e-9 else 1.0)
    u = np.linspace(0.0, 1.0, n)[:, None]
    h00 = 2 * u ** 3 - 3 * u ** 2 + 1
    h10 = u ** 3 - 2 * u ** 2 + u
    h01 = -2 * u ** 3 + 3 * u ** 2
    h11 = u ** 3 - u ** 2
    return h00 * p0 + h10 * scale * t0 + h01 * p1 + h11 * scale * t1


def _backbone_from_points(pts: np.ndarray, sections: int, layout: tuple[int, int, int]
                          ) -> Backbone:
    n_base, n_flex, n_disk = layout
    line = Polyline(pts, 0.0, 0.0)
    base_index = n_base - 1
    shift = line.s[base_index]
    line.s -= shift
    starts, ends = [], []
    i = base_index
    for _ in range(sections):
        starts.append(line.s[i])
        i += n_flex - 1
        ends.append(line.s[i])
        i += n_disk - 1
    length = float(line.s[-1])
    return Backbone(line, length, np.array(starts), np.array(ends), line.tangents[-1].copy(),
                    layout)


def backbone_from_shape(shape: Shape, params: ManipulatorParameters, flex_samples: int = 17,
                        disk_samples: int = 5, base_step_m: float = 2.5e-4) -> Backbone:
    """Sweep the centreline through the joint frames of a model shape (x, z plane)."""
    frames = np.asarray(shape.frames, float)
    pos = frames[:, [0, 2], 3]
    axis = frames[:, [0, 2], 2]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    base_h = params.base_height_m
    n_base = max(2, int(round(base_h / base_step_m)) + 1)
    base = pos[0] - np.outer(np.linspace(1.0, 0.0, n_base), axis[0] * base_h)
    parts = [base]
    for k in range(1, len(frames)):
        disk_bottom = pos[k] - params.disk_height_m * axis[k]
        flex = _hermite(pos[k - 1], axis[k - 1], disk_bottom, axis[k], flex_samples)
        disk = disk_bottom + np.outer(np.linspace(0.0, 1.0, disk_samples),
                                      pos[k] - disk_bottom)
        parts.append(flex[1:])
        parts.append(disk[1:])
    pts = np.vstack(parts)
    return _backbone_from_points(pts, len(frames) - 1, (n_base, flex_samples, disk_samples))

"""A pinhole camera with Brown-Conrady lens distortion, placed in ``scan_base``.

Written for the realistic renderer on its own terms (not the project's ``CameraModel``): the
camera is put somewhere in the room and aimed at a point of the bending plane, possibly
tilted and rolled; a lens distortion can be added. Pixel coordinates follow OpenCV: the
centre of pixel (column j, row i) is (u, v) = (j, i), so a pixel covers [j - 0.5, j + 0.5].
The distortion coefficients (k1, k2, p1, p2, k3) mean what they mean to OpenCV, so that
OpenCV's calibration can estimate them from rendered checkerboards.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotate(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues((_unit(np.asarray(axis, float)) * angle).reshape(3, 1))[0]


@dataclass
class PinholeCamera:
    """Intrinsics, distortion and pose. ``rotation`` maps scan_base vectors into the
    optical frame (x right, y down, z forward); ``centre_m`` is the projection centre."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray
    rotation: np.ndarray
    centre_m: np.ndarray
    _grid: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def aimed(cls, width: int, height: int, target_m: np.ndarray, distance_m: float,
              view_width_m: float, from_side: int = -1, tilt_deg: tuple = (0.0, 0.0),
              roll_deg: float = 0.0, dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0),
              principal_offset_px: tuple = (0.0, 0.0), aspect: float = 1.0) -> PinholeCamera:
        """A camera ``distance_m`` from ``target_m`` (a point of the bending plane).

        ``from_side`` -1 puts it on the -y side of the plane (+x appears to the right of +z),
        +1 on the +y side (+x to the left). ``tilt_deg`` swings the camera position about the
        target (about the image's horizontal, then vertical axis), so the view is oblique
        by that much; ``roll_deg`` turns the image about the optical axis. ``view_width_m``
        is the width seen at the target when not tilted.
        """
        target = np.asarray(target_m, dtype=float)
        forward = np.array([0.0, -float(from_side), 0.0])  # from the camera to the plane
        up = np.array([0.0, 0.0, 1.0])
        right = np.cross(forward, up)
        swing = _rotate(right, np.radians(tilt_deg[0])) @ _rotate(up, np.radians(tilt_deg[1]))
        forward = swing @ forward
        up = swing @ up
        up = _rotate(forward, np.radians(roll_deg)) @ up
        x_c = _unit(np.cross(forward, up))
        y_c = np.cross(forward, x_c)
        rot = np.vstack([x_c, y_c, forward])
        f = width * distance_m / view_width_m
        return cls(width, height, f, f * aspect, (width - 1) / 2.0 + principal_offset_px[0],
                   (height - 1) / 2.0 + principal_offset_px[1], np.asarray(dist, float),
                   rot, target - distance_m * forward)

    # --- matrices in OpenCV's terms -----------------------------------------------------
    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def forward(self) -> np.ndarray:
        return self.rotation[2].copy()

    # --- projection ---------------------------------------------------------------------
    def to_camera(self, points_m: np.ndarray) -> np.ndarray:
        return (np.asarray(points_m, float).reshape(-1, 3) - self.centre_m) @ self.rotation.T

    def distort(self, xn: np.ndarray, yn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2, k3 = self.dist
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
        return xd, yd

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 3) scan_base points [m] -> (N, 2) pixel coordinates (u, v), distorted."""
        pc = self.to_camera(points_m)
        xn, yn = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
        xd, yd = self.distort(xn, yn)
        return np.column_stack([self.fx * xd + self.cx, self.fy * yd + self.cy])

    def normalized(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) undistorted normalised image coordinates."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy])
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)
        out = cv2.undistortPointsIter(uv.reshape(-1, 1, 2), self.matrix, self.dist, None, None,
                                      crit)
        return out.reshape(-1, 2)

    GRID_STEP = 4

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates (rows, cols, 2) at every ``GRID_STEP``-th pixel
        centre, from one step before the image to two past it; the distortion is smooth
        enough that bilinear interpolation between them is exact to about 1e-3 px."""
        if self._grid is None:
            st = self.GRID_STEP
            us = np.arange(-st, self.width + 2 * st, st, dtype=np.float64)
            vs = np.arange(-st, self.height + 2 * st, st, dtype=np.float64)
            u, v = np.meshgrid(us, vs)
            n = self.normalized(np.column_stack([u.ravel(), v.ravel()]))
            self._grid = n.reshape(u.shape + (2,))
        return self._grid

    def rays_at(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit ray directions in scan_base through pixel positions (any shape, sub-pixel)."""
        if self.has_distortion:
            g = self.grid()
            rows, cols = g.shape[:2]
            flat = g.reshape(-1, 2)
            st = float(self.GRID_STEP)
            gu, gv = u / st + 1.0, v / st + 1.0
            uc = np.clip(gu, 0, cols - 1.000001)
            vc = np.clip(gv, 0, rows - 1.000001)
            j0, i0 = uc.astype(np.intp), vc.astype(np.intp)
            fu, fv = (gu - j0)[..., None], (gv - i0)[..., None]   # extrapolates past the edge
            k = i0 * cols + j0
            a, b = flat[k], flat[k + 1]
            c, d = flat[k + cols], flat[k + cols + 1]
            val = a + (b - a) * fu + (c - a) * fv + (a - b - c + d) * fu * fv
            xn, yn = val[..., 0], val[..., 1]
        else:
            xn, yn = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        d = (xn[..., None] * self.rotation[0] + yn[..., None] * self.rotation[1]
             + self.rotation[2])
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def plane_points(self, dirs: np.ndarray, y_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Where rays from the centre along ``dirs`` cross the plane y = ``y_m``:
        ((..., 3) points, (...) ray lengths)."""
        t = (y_m - self.centre_m[1]) / dirs[..., 1]
        return self.centre_m + t[..., None] * dirs, t

    def px_per_m_at(self, point_m: np.ndarray) -> float:
        """Local image scale [px/m] at a point, for a small step across the view."""
        p = np.asarray(point_m, float)
        step = 1e-4 * self.rotation[0]
        a, b = self.project(np.array([p, p + step]))
        return float(np.linalg.norm(b - a) / 1e-4)

"""Mapping between image pixels and the manipulator's bending plane, in metres.

The bending plane is the x-z plane of ``scan_base`` (y = 0). A :class:`PlaneCalibration`
maps a pixel of the camera image to the plane point (x, z) it sees, and back:

    distorted pixel --undistort (if intrinsics known)--> pixel --homography--> (x, z) [m]

Two ways to get one: a checkerboard lying in the bending plane (or parallel to it, at a
known offset, when the intrinsics are calibrated too), see :func:`calibrate_checkerboard`,
or a plain two-point scale with an origin and an axis direction, see
:func:`calibrate_two_point`. :class:`CameraModel` is the full pinhole model (intrinsics and
the pose of ``scan_base`` in the camera frame) the simulated camera renders with; its exact
calibration is :meth:`PlaneCalibration.from_camera_model`. A calibration that knows the
intrinsics also fixes where the camera is: :func:`camera_pose_in_base` (published by
camera_node as the static transform scan_base -> scan_camera_optical).

Nothing here imports rclpy.
"""

from __future__ import annotations

import datetime
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import yaml

from scan_ros.config import ConfigError, read_yaml

X_SIDES = ('right', 'left')


class CalibrationError(ValueError):
    """Calibration input is unusable (one line, names the problem)."""


def _rotation(rvec: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]


@dataclass
class CameraModel:
    """Pinhole camera with lens distortion, and where ``scan_base`` is in its optical frame.

    ``rvec``/``tvec`` transform scan_base coordinates into the camera's optical frame
    (x right, y down, z forward), as OpenCV's ``projectPoints`` expects.
    """

    width: int
    height: int
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray

    @classmethod
    def looking_at_plane(cls, width: int, height: int, field_of_view_m: float = 0.1,
                         distance_m: float = 0.25, centre_m: Sequence[float] = (0.0, 0.014),
                         tilt_rad: Sequence[float] = (0.0, 0.0), roll_rad: float = 0.0,
                         dist_coeffs: Sequence[float] | None = None) -> CameraModel:
        """A camera on the -y side of the bending plane looking at it, image up = +z.

        ``field_of_view_m`` is the width seen at the plane, ``centre_m`` the plane point
        (x, z) at the image centre. ``tilt_rad`` turns the camera about the image's x and
        y axes (so the view is oblique), ``roll_rad`` about the optical axis.
        With no tilt or roll, +x points to the image's right.
        """
        f = width * distance_m / field_of_view_m
        k = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0],
                      [0.0, 0.0, 1.0]])
        # columns: scan_base x, y, z expressed in the optical frame
        r_level = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
        tilt = _rotation(np.array([tilt_rad[0], tilt_rad[1], roll_rad]))
        r = tilt @ r_level
        centre = np.array([centre_m[0], 0.0, centre_m[1]])
        # the plane centre lies on the optical axis at distance_m
        t = np.array([0.0, 0.0, distance_m]) - r @ centre
        dist = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=float)
        return cls(width, height, k, dist, cv2.Rodrigues(r)[0].ravel(), t)

    @property
    def rotation(self) -> np.ndarray:
        return _rotation(self.rvec)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 3) scan_base points [m] -> (N, 2) distorted pixel coordinates."""
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 1, 3)
        px, _ = cv2.projectPoints(pts, np.asarray(self.rvec, float), np.asarray(self.tvec, float),
                                  self.camera_matrix, self.dist_coeffs)
        return px.reshape(-1, 2)


@dataclass
class PlaneCalibration:
    """Pixel <-> bending-plane (x, z) mapping of one image size.

    ``homography`` maps undistorted pixel coordinates (homogeneous) to (x, z, 1) in metres.
    ``camera_matrix``/``dist_coeffs`` are None when the lens distortion is not known (the
    two-point method, or a checkerboard seen in a single image).
    """

    width: int
    height: int
    homography: np.ndarray
    camera_matrix: np.ndarray | None = None
    dist_coeffs: np.ndarray | None = None
    method: str = 'unknown'
    rms_px: float = 0.0
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.homography = np.asarray(self.homography, dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(self.homography)) or not np.isfinite(
                np.linalg.cond(self.homography)) or np.linalg.cond(self.homography) > 1e15:
            raise CalibrationError('the pixel -> plane mapping is not finite and invertible')
        self._inverse = np.linalg.inv(self.homography)
        self._k_inv = None
        if self.camera_matrix is not None:
            self.camera_matrix = np.asarray(self.camera_matrix, dtype=np.float64).reshape(3, 3)
            self.dist_coeffs = np.asarray(
                self.dist_coeffs if self.dist_coeffs is not None else np.zeros(5),
                dtype=np.float64).ravel()
            self._k_inv = np.linalg.inv(self.camera_matrix)

    # --- mapping ------------------------------------------------------------------------
    @property
    def has_distortion(self) -> bool:
        return self.camera_matrix is not None and bool(np.any(self.dist_coeffs != 0))

    def undistort_pixels(self, px: np.ndarray) -> np.ndarray:
        pts = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(pts) == 0:
            return pts
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs,
                                  P=self.camera_matrix)
        return out.reshape(-1, 2)

    def distort_pixels(self, px: np.ndarray) -> np.ndarray:
        pts = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(pts) == 0:
            return pts
        homog = np.column_stack([pts, np.ones(len(pts))]) @ self._k_inv.T
        obj = homog.reshape(-1, 1, 3)
        out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), self.camera_matrix,
                                   self.dist_coeffs)
        return out.reshape(-1, 2)

    def pixels_to_plane(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) image pixels -> (N, 2) plane coordinates (x, z) [m]."""
        pts = self.undistort_pixels(px)
        return _apply_h(self.homography, pts)

    def plane_to_pixels(self, xz: np.ndarray) -> np.ndarray:
        """(N, 2) plane coordinates (x, z) [m] -> (N, 2) image pixels."""
        pts = _apply_h(self._inverse, np.asarray(xz, dtype=np.float64).reshape(-1, 2))
        return self.distort_pixels(pts)

    def px_per_m(self, xz: Sequence[float] = (0.0, 0.0)) -> float:
        """Local image scale at a plane point: pixels per metre (mean of both axes)."""
        p = np.asarray(xz, dtype=np.float64)
        d = 1e-3
        pts = self.plane_to_pixels(np.array([p, p + (d, 0.0), p + (0.0, d)]))
        return float((np.linalg.norm(pts[1] - pts[0]) + np.linalg.norm(pts[2] - pts[0])) / 2 / d)

    def check_size(self, width: int, height: int) -> None:
        if (width, height) != (self.width, self.height):
            raise CalibrationError(
                f'calibration is for {self.width}x{self.height} images, frame is {width}x{height}')

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_camera_model(cls, cam: CameraModel) -> PlaneCalibration:
        """The exact calibration of a known camera (the simulated one)."""
        r = cam.rotation
        # plane point (x, 0, z) -> camera x * r1 + z * r3 + t
        to_px = cam.camera_matrix @ np.column_stack([r[:, 0], r[:, 2], np.asarray(cam.tvec)])
        h = np.linalg.inv(to_px)
        return cls(cam.width, cam.height, h / h[2, 2], cam.camera_matrix.copy(),
                   np.asarray(cam.dist_coeffs, float).copy(), method='camera_model')

    # --- storage ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        def mat(a: np.ndarray | None) -> list | None:
            return None if a is None else np.asarray(a, float).tolist()
        return {
            'method': self.method,
            'image_width': int(self.width),
            'image_height': int(self.height),
            'homography': mat(self.homography),
            'camera_matrix': mat(self.camera_matrix),
            'dist_coeffs': mat(self.dist_coeffs),
            'rms_reprojection_px': float(self.rms_px),
            'm_per_px_at_base': float(1.0 / self.px_per_m()),
            'info': dict(self.info),
        }

    def save(self, path: str | os.PathLike) -> None:
        data = self.to_dict()
        data['created'] = datetime.datetime.now().isoformat(timespec='seconds')
        with open(path, 'w', encoding='utf-8') as stream:
            stream.write('# scan_ros camera calibration: image pixel <-> bending plane (x, z) of '
                         'scan_base [m]\n')
            yaml.safe_dump(data, stream, sort_keys=False)

    @classmethod
    def load(cls, path: str | os.PathLike) -> PlaneCalibration:
        """Read a calibration YAML; a missing or malformed file raises ConfigError."""
        data = read_yaml(path)
        if not isinstance(data, dict):
            raise ConfigError(f'{path}: not a camera calibration (expected a mapping)')
        try:
            width, height = int(data['image_width']), int(data['image_height'])
            h = np.asarray(data['homography'], dtype=np.float64)
            k = data.get('camera_matrix')
            dist = data.get('dist_coeffs')
            k = None if k is None else np.asarray(k, dtype=np.float64)
            dist = None if dist is None else np.asarray(dist, dtype=np.float64)
        except KeyError as exc:
            raise ConfigError(f'{path}: camera calibration lacks {exc.args[0]!r}') from None
        except (TypeError, ValueError):
            raise ConfigError(f'{path}: camera calibration has a non-numeric entry') from None
        if h.shape != (3, 3) or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-30:
            raise ConfigError(f'{path}: homography must be an invertible 3x3 matrix')
        if k is not None and k.shape != (3, 3):
            raise ConfigError(f'{path}: camera_matrix must be 3x3')
        if width <= 0 or height <= 0:
            raise ConfigError(f'{path}: image size must be positive')
        return cls(width, height, h, k, dist, method=str(data.get('method', 'unknown')),
                   rms_px=float(data.get('rms_reprojection_px', 0.0)),
                   info=dict(data.get('info') or {}))


def camera_pose_in_base(cal: PlaneCalibration) -> np.ndarray | None:
    """The camera's optical frame in scan_base (4x4), or None without intrinsics.

    The inverse homography maps the plane point (x, z, 1) to the undistorted pixel
    K [r1 r3 t] (x, z, 1)^T up to scale, where r1, r3 are scan_base's x and z axes in the
    optical frame and t its origin there (the plane is scan_base's y = 0). So
    K^-1 H^-1 = s [r1 r3 t]: s from the lengths of the first two columns, its sign from
    the plane lying in front of the camera (t_z > 0), r2 = r3 x r1, the nearest rotation
    (SVD). Returns [R^T, -R^T t]: the camera's axes and origin in scan_base.
    """
    if cal.camera_matrix is None:
        return None
    m = np.linalg.inv(cal.camera_matrix) @ np.linalg.inv(cal.homography)
    scale = (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1])) / 2.0
    if m[2, 2] < 0:
        scale = -scale
    r1, r3, t = m[:, 0] / scale, m[:, 1] / scale, m[:, 2] / scale
    u, _, vt = np.linalg.svd(np.column_stack([r1, np.cross(r3, r1), r3]))
    rot = u @ vt
    pose = np.eye(4)
    pose[:3, :3] = rot.T
    pose[:3, 3] = -rot.T @ t
    return pose


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    homog = pts @ h[:, :2].T + h[:, 2]
    return homog[:, :2] / homog[:, 2:3]


def _axes_in_image(origin_px: Sequence[float], axis_px: Sequence[float],
                   x_side: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit image directions of +z (origin -> axis point) and of +x (to its right/left)."""
    if x_side not in X_SIDES:
        raise CalibrationError(f'x side must be one of {", ".join(X_SIDES)}, got {x_side!r}')
    o = np.asarray(origin_px, dtype=float)
    dz = np.asarray(axis_px, dtype=float) - o
    n = np.linalg.norm(dz)
    if not np.isfinite(n) or n < 5.0:
        raise CalibrationError('origin and axis points must be at least 5 px apart')
    dz /= n
    # image coordinates have y down: the right-hand side of an upward axis is (-dz_v, dz_u)
    dx = np.array([-dz[1], dz[0]])
    return dz, dx if x_side == 'right' else -dx


def _plane_to_base(o: np.ndarray, z_dir: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """3x3 map of plane coordinates to (x, z) of scan_base: origin o, +z along z_dir."""
    z_dir = z_dir / np.linalg.norm(z_dir)
    x_dir = x_hint - np.dot(x_hint, z_dir) * z_dir
    x_dir /= np.linalg.norm(x_dir)
    return np.array([[x_dir[0], x_dir[1], -np.dot(x_dir, o)],
                     [z_dir[0], z_dir[1], -np.dot(z_dir, o)],
                     [0.0, 0.0, 1.0]])


def calibrate_two_point(width: int, height: int, origin_px: Sequence[float],
                        axis_px: Sequence[float], distance_m: float | None = None,
                        scale_points_px: Sequence[float] | None = None,
                        scale_distance_m: float | None = None,
                        x_side: str = 'right') -> PlaneCalibration:
    """Similarity calibration from image points; no lens model.

    ``origin_px`` is the base point (scan_base origin), ``axis_px`` a point on the straight
    manipulator's axis (+z). The scale comes from ``distance_m`` between those two points, or
    from two other points ``scale_points_px`` (u1, v1, u2, v2) ``scale_distance_m`` apart.
    """
    dz, dx = _axes_in_image(origin_px, axis_px, x_side)
    if scale_points_px is not None:
        sp = np.asarray(scale_points_px, dtype=float).reshape(2, 2)
        px_dist, metres = float(np.linalg.norm(sp[1] - sp[0])), scale_distance_m
    else:
        px_dist = float(np.linalg.norm(np.asarray(axis_px, float) - np.asarray(origin_px, float)))
        metres = distance_m
    if metres is None or not metres > 0:
        raise CalibrationError('two-point calibration needs a positive distance in metres')
    if px_dist < 5.0:
        raise CalibrationError('the scale points must be at least 5 px apart')
    s = metres / px_dist
    o = np.asarray(origin_px, dtype=float)
    h = np.array([[s * dx[0], s * dx[1], -s * np.dot(dx, o)],
                  [s * dz[0], s * dz[1], -s * np.dot(dz, o)],
                  [0.0, 0.0, 1.0]])
    return PlaneCalibration(width, height, h, method='two_point',
                            info={'m_per_px': s, 'x_side': x_side})


def find_board(image: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Inner corners (cols*rows, 2) of a checkerboard, refined to sub-pixel, or None."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=flags)
    if not found:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
    return corners.reshape(-1, 2).astype(np.float64)


def board_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """Board coordinates (X, Y) [m] of the inner corners, in findChessboardCorners order."""
    xs, ys = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64) * square_m


def calibrate_checkerboard(images: Sequence[np.ndarray], cols: int, rows: int, square_m: float,
                           origin_px: Sequence[float], axis_px: Sequence[float],
                           x_side: str = 'right', plane_offset_m: float = 0.0,
                           names: Sequence[str] | None = None) -> PlaneCalibration:
    """Checkerboard calibration: ``images[0]`` shows the board in the bending plane.

    With three or more images the intrinsics and lens distortion are calibrated too
    (the board seen from different angles); with fewer the mapping is the board's plane
    homography alone. ``plane_offset_m`` is how far the bending plane lies in front of the
    board (toward the camera) and needs calibrated intrinsics.
    ``origin_px``/``axis_px`` are the base point and a point on the straight axis (+z) in
    ``images[0]``.
    """
    if not images:
        raise CalibrationError('no calibration image')
    if cols < 2 or rows < 2 or not square_m > 0:
        raise CalibrationError('board needs at least 2x2 inner corners and a positive square')
    names = list(names) if names else [f'image {i}' for i in range(len(images))]
    h0, w0 = images[0].shape[:2]
    obj2 = board_points(cols, rows, square_m)
    obj3 = np.column_stack([obj2, np.zeros(len(obj2))]).astype(np.float32)
    corners = []
    for img, name in zip(images, names, strict=True):
        if img.shape[:2] != (h0, w0):
            raise CalibrationError(f'{name}: size differs from the first image')
        c = find_board(img, cols, rows)
        if c is None:
            raise CalibrationError(f'no {cols}x{rows} checkerboard found in {name}')
        corners.append(c)
    k = dist = None
    info: dict = {'board_cols': cols, 'board_rows': rows, 'square_m': float(square_m),
                  'images': len(images), 'x_side': x_side}
    if len(images) >= 3:
        rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
            [obj3] * len(corners), [c.astype(np.float32).reshape(-1, 1, 2) for c in corners],
            (w0, h0), None, None, flags=cv2.CALIB_FIX_K3)
        info['intrinsics_rms_px'] = float(rms)
        dist = dist.ravel()
    elif plane_offset_m != 0.0:
        raise CalibrationError('a plane offset needs the intrinsics: give at least 3 images')
    probe = PlaneCalibration(w0, h0, np.eye(3), k, dist)
    und = probe.undistort_pixels(corners[0])
    h_board, _ = cv2.findHomography(und, obj2, 0)
    if h_board is None:
        raise CalibrationError('checkerboard homography failed (degenerate corners)')
    rms_px = _board_rms(h_board, und, obj2)
    if k is not None:
        # the board's pose in the camera frame (kept for reference; needed for an offset)
        _, rvec, tvec = cv2.solvePnP(obj3, corners[0].reshape(-1, 1, 2), k, dist)
        r = _rotation(rvec)
        t = tvec.ravel()
        info.update(board_rvec=rvec.ravel().tolist(), board_tvec_m=t.tolist())
        if plane_offset_m != 0.0:
            normal = r[:, 2] if np.dot(r[:, 2], t) < 0 else -r[:, 2]  # toward the camera
            to_px = k @ np.column_stack([r[:, 0], r[:, 1], t + plane_offset_m * normal])
            h_board = np.linalg.inv(to_px)
            info['plane_offset_m'] = float(plane_offset_m)
    board_cal = PlaneCalibration(w0, h0, h_board / h_board[2, 2], k, dist)
    o_b, a_b = board_cal.pixels_to_plane(np.array([origin_px, axis_px], dtype=float))
    dz, dx = _axes_in_image(origin_px, axis_px, x_side)
    side_b = board_cal.pixels_to_plane(np.asarray(origin_px, float) + 20.0 * dx)[0]
    to_base = _plane_to_base(o_b, a_b - o_b, side_b - o_b)
    h = to_base @ board_cal.homography
    return PlaneCalibration(w0, h0, h / h[2, 2], k, dist, method='checkerboard', rms_px=rms_px,
                            info=info)


def _board_rms(h_board: np.ndarray, und_px: np.ndarray, obj2: np.ndarray) -> float:
    back = _apply_h(np.linalg.inv(h_board), obj2)
    return float(np.sqrt(np.mean(np.sum((back - und_px) ** 2, axis=1))))


class PixelScale:
    """How long a plane distance looks in the image, anywhere in it: the local Jacobian of
    the pixel -> plane mapping on a coarse grid (lens distortion and perspective vary it
    smoothly), interpolated bilinearly."""

    def __init__(self, cal: PlaneCalibration, step_px: float = 16.0) -> None:
        self.step = float(step_px)
        xs = np.arange(0.0, cal.width + self.step, self.step)
        ys = np.arange(0.0, cal.height + self.step, self.step)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        e = 0.5
        plane = cal.pixels_to_plane(np.vstack([pts - (e, 0), pts + (e, 0), pts - (0, e),
                                               pts + (0, e)]))
        k = len(pts)
        du = (plane[k:2 * k] - plane[:k]) / (2 * e)          # d(plane)/d(u)
        dv = (plane[3 * k:] - plane[2 * k:3 * k]) / (2 * e)  # d(plane)/d(v)
        # (rows, cols, 4): [dx/du, dx/dv, dz/du, dz/dv]
        self.grid = np.stack([du[:, 0], dv[:, 0], du[:, 1], dv[:, 1]], axis=1).reshape(
            len(ys), len(xs), 4)
        self.rows, self.cols = len(ys), len(xs)
        self._cells = self.grid.tolist()    # read per profile: plain floats are cheaper

    def _corners(self, x: float, y: float) -> tuple[list, list, list, list, float, float]:
        """The grid's four cells around pixel (x, y) and the bilinear weights (fx, fy)."""
        gx = min(max(x / self.step, 0.0), self.cols - 1.000001)
        gy = min(max(y / self.step, 0.0), self.rows - 1.000001)
        i, j = int(gy), int(gx)
        r0, r1 = self._cells[i], self._cells[i + 1]
        return r0[j], r0[j + 1], r1[j], r1[j + 1], gx - j, gy - i

    def jacobian(self, x: float, y: float) -> tuple[float, float, float, float]:
        """d(plane)/d(pixel) at (x, y): (dx/du, dx/dv, dz/du, dz/dv) [m/px]."""
        p0, q0, u0, w0, fx, fy = self._corners(x, y)
        ex, ey = 1 - fx, 1 - fy
        m = [(p * ex + q * fx) * ey + (u * ex + w * fx) * fy
             for p, q, u, w in zip(p0, q0, u0, w0, strict=True)]
        return m[0], m[1], m[2], m[3]

    def width_px(self, length_m: float, x: float, y: float, tx: float, ty: float) -> float:
        """How wide a band ``length_m`` wide in the plane looks at pixel (x, y) across the
        image direction (tx, ty) it runs along [px]."""
        # the Jacobian's four entries written out: this runs once per cross profile
        p0, q0, u0, w0, fx, fy = self._corners(x, y)
        ex, ey = 1 - fx, 1 - fy
        a = (p0[0] * ex + q0[0] * fx) * ey + (u0[0] * ex + w0[0] * fx) * fy
        b = (p0[1] * ex + q0[1] * fx) * ey + (u0[1] * ex + w0[1] * fx) * fy
        c = (p0[2] * ex + q0[2] * fx) * ey + (u0[2] * ex + w0[2] * fx) * fy
        d = (p0[3] * ex + q0[3] * fx) * ey + (u0[3] * ex + w0[3] * fx) * fy
        # the band's direction and normal in the plane
        px_, pz = a * tx + b * ty, c * tx + d * ty
        norm = math.hypot(px_, pz)
        if norm <= 0:
            return 0.0
        nx, nz = -pz / norm, px_ / norm
        # one pixel across the image direction, in plane metres along the band's normal
        ux, uy = -ty, tx
        across = abs(nx * (a * ux + b * uy) + nz * (c * ux + d * uy))
        return length_m / across if across > 0 else 0.0

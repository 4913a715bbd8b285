"""Calibrating a session's camera the way a bench user does, with the project's own tool.

The user prints a checkerboard, holds it in the bending plane (the manipulator out of the
way) and grabs a frame; with a distorting lens they add a few more frames of the board
tilted and moved about, so that ``camera_calibrate`` calibrates the lens too. They click
the base point (where the tube leaves the 5 mm base, scan_base z = 5 mm) and the tip of
the straight manipulator (z = 43 mm) in a frame, zoomed in, to a quarter pixel. The
boards are rendered here like any other frame (same camera, lights, background, sensor
and JPEG); ``camera_calibrate checkerboard`` and ``camera_calibrate two-point`` are run on
them as a user would run them, and their YAML files are what a tracker gets. Nothing of
the true camera is handed over except through those images and clicks.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from scan_ros.cli import camera_calibrate
from scan_ros.hardware.camera.scene.camera import PinholeCamera
from scan_ros.hardware.camera.scene.compose import Stage
from scan_ros.hardware.camera.scene.objects import Patch
from scan_ros.hardware.camera.scene.sensor import capture
from scan_ros.hardware.camera.scene.session import Session
from scan_ros.tracking.calibration import PlaneCalibration

BASE_POINT = np.array([0.0, 0.0, 0.005])
STRAIGHT_TIP = np.array([0.0, 0.0, 0.043])
CLICK_STEP_PX = 0.25
TEXELS_PER_SQUARE = 48


@dataclass
class Calibration:
    checkerboard: PlaneCalibration
    two_point: PlaneCalibration
    checkerboard_file: Path
    two_point_file: Path
    board_images: list[Path]
    origin_px: tuple[float, float]
    axis_px: tuple[float, float]
    x_side: str
    board: tuple[int, int, float]     # inner corners (cols, rows), square [m]


def clicks(cam: PinholeCamera) -> tuple[tuple[float, float], tuple[float, float], str]:
    """The user's clicks on the base point and the straight tip, and the image side +x
    lies on (with +z pointing up the axis)."""
    o, a, x = cam.project(np.array([BASE_POINT, STRAIGHT_TIP, BASE_POINT + [0.01, 0, 0]]))
    dz = a - o
    right = np.array([-dz[1], dz[0]])
    side = 'right' if np.dot(x - o, right) > 0 else 'left'

    def snap(p: np.ndarray) -> tuple[float, float]:
        return tuple(float(v) for v in np.round(p / CLICK_STEP_PX) * CLICK_STEP_PX)
    return snap(o), snap(a), side


def board_texture(cols: int, rows: int, blur_texels: float) -> np.ndarray:
    """A printed board: (cols + 1) x (rows + 1) squares with a one-square white margin."""
    n = TEXELS_PER_SQUARE
    sq_x, sq_y = cols + 3, rows + 3
    yy, xx = np.mgrid[0:sq_y * n, 0:sq_x * n]
    i, j = yy // n - 1, xx // n - 1
    inside = (i >= 0) & (i <= rows) & (j >= 0) & (j <= cols)
    black = inside & ((i + j) % 2 == 0)
    tex = np.where(black, 0.045, 0.80).astype(np.float32)
    if blur_texels > 0.3:
        tex = cv2.GaussianBlur(tex, (0, 0), blur_texels)
    return np.repeat(tex[..., None], 3, axis=2) * np.array([1.0, 1.0, 0.97], np.float32)


def _board_layout(cam: PinholeCamera) -> tuple[int, int, float]:
    ppm = cam.px_per_m_at(np.array([0.0, 0.0, 0.02]))
    view_w, view_h = cam.width / ppm, cam.height / ppm
    for square in (0.005, 0.004, 0.003, 0.0025, 0.002):
        cols = int(np.clip(round(0.62 * view_w / square) - 1, 5, 13))
        rows = int(np.clip(round(0.62 * view_h / square) - 1, 4, 10))
        if (cols - rows) % 2 == 0:
            rows -= 1
        if square * ppm >= 14 and (cols + 3) * square < 0.85 * view_w and \
                (rows + 3) * square < 0.85 * view_h:
            return cols, rows, square
    return 7, 4, 0.002


def _view_centre(cam: PinholeCamera) -> np.ndarray:
    """Where the optical axis meets the bending plane."""
    f = cam.forward
    t = (0.0 - cam.centre_m[1]) / f[1]
    return cam.centre_m + t * f


def _board_pose(cam: PinholeCamera, layout: tuple[int, int, float], rng: np.random.Generator,
                tilted: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    cols, rows, square = layout
    size = np.array([(cols + 3) * square, (rows + 3) * square])
    centre = _view_centre(cam)
    ang = np.radians(rng.uniform(-5, 5))
    u = np.array([np.cos(ang), 0.0, np.sin(ang)])
    v = np.array([-np.sin(ang), 0.0, np.cos(ang)])
    if tilted:
        axis = rng.normal(size=3)
        axis[1] = 0.0
        axis /= np.linalg.norm(axis)
        rot = cv2.Rodrigues(axis * np.radians(rng.uniform(15, 35)))[0]
        u, v = rot @ u, rot @ v
        ppm = cam.px_per_m_at(centre)
        centre = centre + np.array([rng.uniform(-0.3, 0.3) * cam.width / ppm, 0.0,
                                    rng.uniform(-0.3, 0.3) * cam.height / ppm])
        centre = centre + rng.uniform(-0.01, 0.01) * np.array([0.0, 1.0, 0.0])
    origin = centre - size[0] / 2 * u - size[1] / 2 * v
    corners = [origin + (1.0 + i) * square * u + (1.0 + j) * square * v   # of the squares
               for i in range(cols + 2) for j in range(rows + 2)]
    px = cam.project(np.array(corners))
    margin = 16.0
    if np.any(px < margin) or np.any(px[:, 0] > cam.width - margin) or \
            np.any(px[:, 1] > cam.height - margin):
        return None
    return origin, u, v


def render_boards(session: Session, rng: np.random.Generator) -> tuple[list[np.ndarray],
                                                                         tuple[int, int, float]]:
    """Frames of the board: in the bending plane first, then (with a distorting lens)
    five tilted views."""
    cam = session.camera
    layout = _board_layout(cam)
    cols, rows, square = layout
    ppm = cam.px_per_m_at(_view_centre(cam))
    texture = board_texture(cols, rows, 0.5 * TEXELS_PER_SQUARE / (square * ppm))
    size = ((cols + 3) * square, (rows + 3) * square)
    count = 6 if session.spec.lens != 'none' else 1
    built = session.ensure_stage().background
    images = []
    attempts = 0
    while len(images) < count:
        attempts += 1
        if attempts > 400:
            raise RuntimeError(f'{session.spec.name}: cannot place the checkerboard in view')
        pose = _board_pose(cam, layout, rng, tilted=len(images) > 0)
        if pose is None:
            if len(images) == 0:
                layout = (max(3, layout[0] - 2), max(3, layout[1] - 2), layout[2])
                cols, rows, square = layout
                texture = board_texture(cols, rows, 0.5 * TEXELS_PER_SQUARE / (square * ppm))
                size = ((cols + 3) * square, (rows + 3) * square)
            continue
        origin, u, v = pose
        board = Patch(origin, u, v, size, texture)
        stage = Stage(cam, session.lighting, session.background, [board], session.samples, built)
        image, _ = capture(stage.radiance([]), session.frame_sensor(1000 + len(images)),
                           cam.fx, rng)
        images.append(image)
    return images, layout


def _run(args: list[str]) -> None:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = camera_calibrate.main(args)
    if status != 0:
        raise RuntimeError(f'camera_calibrate {" ".join(args[:1])} failed: '
                           f'{err.getvalue().strip() or out.getvalue().strip()}')


def calibrate(session: Session, folder: str | Path) -> Calibration:
    """Board images and both calibration files of a session, written into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([session.spec.seed, 77])
    images, (cols, rows, square) = render_boards(session, rng)
    paths = []
    for i, image in enumerate(images):
        path = folder / f'board_{i}.png'
        cv2.imwrite(str(path), image)
        paths.append(path)
    origin, axis, side = clicks(session.camera)
    pick = [f'--origin-px={origin[0]},{origin[1]}', f'--axis-px={axis[0]},{axis[1]}',
            '--x-side', side]
    board_file = folder / 'calibration_checkerboard.yaml'
    args = ['checkerboard']
    for path in paths:
        args += ['--image', str(path)]
    _run(args + ['--board', f'{cols}x{rows}', '--square-m', f'{square}', *pick,
                 '-o', str(board_file)])
    two_file = folder / 'calibration_two_point.yaml'
    _run(['two-point', '--image', str(paths[0]), *pick,
          '--distance-m', f'{STRAIGHT_TIP[2] - BASE_POINT[2]}', '-o', str(two_file)])
    return Calibration(PlaneCalibration.load(board_file), PlaneCalibration.load(two_file),
                       board_file, two_file, paths, origin, axis, side, (cols, rows, square))

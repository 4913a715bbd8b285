"""Calibration round trips: rendered checkerboards and two-point scales against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from scan_ros.config import ConfigError
from scan_ros.hardware.camera.render import render_checkerboard
from scan_ros.tracking.calibration import (
    CalibrationError,
    CameraModel,
    PlaneCalibration,
    calibrate_checkerboard,
    calibrate_two_point,
)

# plane points over the manipulator's workspace (x, z) [m]
GRID = np.array([[x, z] for x in np.linspace(-0.035, 0.035, 8)
                 for z in np.linspace(-0.005, 0.045, 8)])


def _cam(tilt=(0.0, 0.0), dist=None, roll=0.0) -> CameraModel:
    return CameraModel.looking_at_plane(1280, 720, 0.12, 0.25, centre_m=(0.0, 0.019),
                                        tilt_rad=tilt, roll_rad=roll, dist_coeffs=dist)


def _mapping_error(cal: PlaneCalibration, cam: CameraModel, y_m: float = 0.0) -> float:
    """Worst error [m] of pixel -> plane over the workspace (points in the plane y = y_m)."""
    px = cam.project(np.column_stack([GRID[:, 0], np.full(len(GRID), y_m), GRID[:, 1]]))
    return float(np.max(np.linalg.norm(cal.pixels_to_plane(px) - GRID, axis=1)))


def _axis_px(cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Image points of the scan_base origin and of a point 30 mm up the straight axis."""
    return cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.03]]))


def test_exact_model_calibration_round_trips():
    cam = _cam(tilt=(0.3, -0.15), dist=[-0.1, 0.03, 0.001, -0.001, 0.0], roll=0.2)
    cal = PlaneCalibration.from_camera_model(cam)
    assert _mapping_error(cal, cam) < 1e-7
    px = cam.project(np.column_stack([GRID[:, 0], np.zeros(len(GRID)), GRID[:, 1]]))
    assert np.allclose(cal.plane_to_pixels(GRID), px, atol=1e-4)


def test_checkerboard_single_view_oblique():
    cam = _cam(tilt=(0.25, 0.12))
    img, truth = render_checkerboard(cam, 9, 6, 0.005, first_corner_xz=(-0.02, 0.04))
    o, a = _axis_px(cam)
    cal = calibrate_checkerboard([img], 9, 6, 0.005, o, a)
    err = _mapping_error(cal, cam)
    print(f'\ncheckerboard, 1 oblique view: worst mapping error {1000 * err:.4f} mm, '
          f'board reprojection {cal.rms_px:.3f} px')
    assert cal.camera_matrix is None and cal.rms_px < 0.3
    assert err < 0.05e-3
    # the corners themselves come back where they are
    assert np.max(np.abs(cal.pixels_to_plane(cam.project(np.column_stack(
        [truth[:, 0], np.zeros(len(truth)), truth[:, 1]]))) - truth)) < 0.03e-3


def _views(cam_kw: dict, y_m: float = 0.0) -> list[np.ndarray]:
    images = []
    for i, (tx, ty) in enumerate([(0.0, 0.0), (0.35, 0.0), (-0.3, 0.25), (0.0, -0.35),
                                  (0.25, 0.3)]):
        cam = _cam(tilt=(cam_kw['tilt'][0] + tx, cam_kw['tilt'][1] + ty), dist=cam_kw['dist'])
        img, _ = render_checkerboard(cam, 11, 7, 0.006, first_corner_xz=(-0.03, 0.044),
                                     y_m=y_m, seed=i)
        images.append(img)
    return images


def test_checkerboard_with_lens_distortion_needs_several_views():
    kw = dict(tilt=(0.1, 0.05), dist=[-0.15, 0.05, 0.0, 0.0, 0.0])
    cam = _cam(**kw)
    images = _views(kw)
    o, a = _axis_px(cam)
    single = calibrate_checkerboard(images[:1], 11, 7, 0.006, o, a)
    several = calibrate_checkerboard(images, 11, 7, 0.006, o, a)
    e1, e5 = _mapping_error(single, cam), _mapping_error(several, cam)
    print(f'\ndistorted lens: worst mapping error 1 view {1000 * e1:.3f} mm, '
          f'5 views {1000 * e5:.4f} mm')
    assert several.camera_matrix is not None
    assert e5 < 0.05e-3 and e1 > 3 * e5


def test_checkerboard_behind_the_bending_plane():
    """The board sits 4 mm behind the manipulator: the offset moves the mapped plane."""
    kw = dict(tilt=(0.1, 0.05), dist=None)
    cam = _cam(**kw)
    images = _views(kw, y_m=0.004)          # the camera is on the -y side
    o, a = _axis_px(cam)
    plain = calibrate_checkerboard(images, 11, 7, 0.006, o, a)
    shifted = calibrate_checkerboard(images, 11, 7, 0.006, o, a, plane_offset_m=0.004)
    e_plain, e_shifted = _mapping_error(plain, cam), _mapping_error(shifted, cam)
    print(f'\nboard 4 mm behind the plane: worst error {1000 * e_plain:.3f} mm without the '
          f'offset, {1000 * e_shifted:.4f} mm with it')
    assert e_plain > 0.2e-3 and e_shifted < 0.05e-3
    with pytest.raises(CalibrationError, match='at least 3 images'):
        calibrate_checkerboard(images[:1], 11, 7, 0.006, o, a, plane_offset_m=0.004)


def test_two_point_scale_and_orientation():
    cam = _cam()
    o, a = _axis_px(cam)
    cal = calibrate_two_point(1280, 720, o, a, distance_m=0.03)
    assert _mapping_error(cal, cam) < 0.02e-3
    mirrored = calibrate_two_point(1280, 720, o, a, distance_m=0.03, x_side='left')
    px = cam.project(np.array([[0.01, 0.0, 0.02]]))
    assert mirrored.pixels_to_plane(px)[0] == pytest.approx([-0.01, 0.02], abs=2e-5)
    # scale from two other points
    p = cam.project(np.array([[-0.02, 0.0, 0.01], [0.02, 0.0, 0.01]])).ravel()
    other = calibrate_two_point(1280, 720, o, a, scale_points_px=p, scale_distance_m=0.04)
    assert _mapping_error(other, cam) < 0.02e-3
    with pytest.raises(CalibrationError, match='5 px apart'):
        calibrate_two_point(1280, 720, o, o + 1, distance_m=0.03)


def test_no_board_is_a_one_line_error():
    img = np.full((720, 1280, 3), 128, np.uint8)
    with pytest.raises(CalibrationError, match='no 9x6 checkerboard found in board.png'):
        calibrate_checkerboard([img], 9, 6, 0.005, (600, 600), (600, 300), names=['board.png'])


def test_yaml_round_trip_and_bad_files(tmp_path):
    cam = _cam(tilt=(0.2, 0.0), dist=[-0.05, 0.0, 0.0, 0.0, 0.0])
    cal = PlaneCalibration.from_camera_model(cam)
    path = tmp_path / 'cal.yaml'
    cal.save(path)
    back = PlaneCalibration.load(path)
    assert back.width == 1280 and back.height == 720 and back.method == 'camera_model'
    assert _mapping_error(back, cam) < 1e-7
    bad = tmp_path / 'bad.yaml'
    bad.write_text('image_width: 640\nimage_height: 480\n')
    with pytest.raises(ConfigError, match="lacks 'homography'"):
        PlaneCalibration.load(bad)
    bad.write_text('image_width: 640\nimage_height: 480\nhomography: [[1, 0], [0, 1]]\n')
    with pytest.raises(ConfigError, match='3x3'):
        PlaneCalibration.load(bad)
    bad.write_text('homography: [unclosed\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        PlaneCalibration.load(bad)
    with pytest.raises(ConfigError, match='no such file'):
        PlaneCalibration.load(tmp_path / 'missing.yaml')

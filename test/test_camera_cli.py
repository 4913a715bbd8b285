"""camera_calibrate: writes a calibration the tracker can use; bad input is one line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
from camera_scenes import bench_camera, model_shapes

from scan_ros.cli.camera_calibrate import main
from scan_ros.hardware.camera.render import ManipulatorRenderer, RenderStyle, render_checkerboard
from scan_ros.tracking.calibration import PlaneCalibration
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig


def _points(cam) -> tuple[str, str]:
    o, a = cam.project(np.array([[0.0, 0.0, 0.005], [0.0, 0.0, 0.035]]))
    return f'{o[0]:.3f},{o[1]:.3f}', f'{a[0]:.3f},{a[1]:.3f}'


def test_checkerboard_file_to_tracking(tmp_path, capsys):
    """Calibrate on a rendered board, then track a rendered manipulator through the file."""
    cam = bench_camera(tilt_rad=(0.2, 0.0))
    board, _ = render_checkerboard(cam, 9, 6, 0.005, first_corner_xz=(-0.02, 0.04))
    cv2.imwrite(str(tmp_path / 'board.png'), board)
    origin, axis = _points(cam)
    out = tmp_path / 'cal.yaml'
    code = main(['checkerboard', '--image', str(tmp_path / 'board.png'), '--board', '9x6',
                 '--square-m', '0.005', '--origin-px', origin, '--axis-px', axis,
                 '-o', str(out)])
    printed = capsys.readouterr().out.strip()
    assert code == 0 and printed.startswith(f'wrote {out}') and '\n' not in printed
    cal = PlaneCalibration.load(out)
    renderer = ManipulatorRenderer(cam, RenderStyle())
    tracker = BackboneTracker(cal, TrackerConfig(confirm_frames=1))
    label, shape = model_shapes()[3]
    res = tracker.measure(renderer.render(shape))
    assert res.ok, res.reason
    # the origin and axis were picked at sub-pixel precision here; by hand expect ~1 px
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.1e-3


def test_two_point_from_an_image(tmp_path, capsys):
    cam = bench_camera()
    img = ManipulatorRenderer(cam, RenderStyle()).render(model_shapes()[0][1])
    cv2.imwrite(str(tmp_path / 'straight.png'), img)
    origin, axis = _points(cam)
    out = tmp_path / 'two.yaml'
    assert main(['two-point', '--image', str(tmp_path / 'straight.png'), '--origin-px', origin,
                 '--axis-px', axis, '--distance-m', '0.03', '-o', str(out)]) == 0
    cal = PlaneCalibration.load(out)
    tip_px = cam.project(np.array([[0.0, 0.0, 0.043]]))
    assert cal.pixels_to_plane(tip_px)[0] == pytest.approx([0.0, 0.043], abs=2e-5)
    assert 'two_point' in capsys.readouterr().out


def _one_line_error(capsys, argv, code):
    assert main(argv) == code
    err = capsys.readouterr().err.strip()
    assert err.startswith('camera_calibrate: error: ') and '\n' not in err, err
    return err


def test_errors_are_one_line(tmp_path, capsys):
    blank = tmp_path / 'blank.png'
    cv2.imwrite(str(blank), np.full((480, 640, 3), 128, np.uint8))
    base = ['--origin-px', '320,400', '--axis-px', '320,100', '-o', str(tmp_path / 'c.yaml')]
    err = _one_line_error(capsys, ['checkerboard', '--image', str(blank), '--board', '9x6',
                                   '--square-m', '0.005', *base], 3)
    assert 'no 9x6 checkerboard' in err
    err = _one_line_error(capsys, ['checkerboard', '--image', str(blank), '--board', 'nine',
                                   '--square-m', '0.005', *base], 2)
    assert '--board' in err
    err = _one_line_error(capsys, ['two-point', '--image', str(tmp_path / 'missing.png'),
                                   '--distance-m', '0.03', *base], 2)
    assert 'missing.png' in err
    err = _one_line_error(capsys, ['two-point', '--image', str(blank), *base], 2)
    assert '--distance-m' in err
    err = _one_line_error(capsys, ['two-point', '--image', str(blank), '--distance-m', '-1',
                                   *base], 2)
    assert '> 0' in err
    err = _one_line_error(capsys, ['two-point', '--device', '/dev/video_missing',
                                   '--distance-m', '0.03', *base], 3)
    assert '/dev/video_missing' in err
    err = _one_line_error(capsys, ['two-point', '--image', str(blank), '--distance-m', '0.03',
                                   '--origin-px', '1,2', '--axis-px', '1,2',
                                   '-o', str(tmp_path / 'c.yaml')], 2)
    assert 'apart' in err
    err = _one_line_error(capsys, ['two-point', '--image', str(blank), '--distance-m', '0.03',
                                   '--origin-px', '320,400', '--axis-px', '320,100',
                                   '-o', str(tmp_path / 'no_dir' / 'c.yaml')], 2)
    assert 'cannot write' in err
    _one_line_error(capsys, [], 2)


def test_console_script_has_no_traceback(tmp_path):
    exe = shutil.which('camera_calibrate')
    cmd = [exe] if exe else [sys.executable, '-m', 'scan_ros.cli.camera_calibrate']
    proc = subprocess.run([*cmd, 'two-point', '--image', str(tmp_path / 'none.png'),
                           '--origin-px', '1,1', '--axis-px', '1,100', '--distance-m', '0.03',
                           '-o', str(tmp_path / 'c.yaml')],
                          capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert proc.returncode == 2
    assert proc.stderr.count('\n') == 1 and 'Traceback' not in proc.stderr


@pytest.mark.parametrize('extra, words', [
    (['--distance-m', '0.03', '--origin-z-m', 'nan'], '--origin-z-m must be finite'),
    (['--distance-m', '0.03', '--origin-z-m', '-inf'], '--origin-z-m must be finite'),
    (['--distance-m', '0.03', '--origin-z-m', '1e300'], '--origin-z-m must be <='),
    (['--distance-m', 'inf'], '--distance-m must be finite'),
    (['--distance-m', '1e300'], '--distance-m must be <='),
    (['--distance-m', '1e-300'], 'mm per pixel'),
    (['--distance-m', '0'], '--distance-m must be > 0'),
    (['--scale-px', '10,10,10,10', '--scale-distance-m', '0.01'], 'apart'),
    (['--scale-px', '10,10,100,10', '--scale-distance-m', '0'], '> 0'),
    (['--distance-m', '0.03', '--origin-px', '-5,100'], '--origin-px -5,100 is outside'),
    (['--distance-m', '0.03', '--origin-px=-5,100'], '--origin-px -5,100 is outside'),
    (['--distance-m', '0.03', '--origin-px', '320,480'], 'outside the 640x480 image'),
    (['--distance-m', '0.03', '--axis-px', '-700,100'], 'more than an image size outside'),
    (['--distance-m', '0.03', '--axis-px', '320,1e9'], 'more than an image size outside'),
    (['--distance-m', '0.03', '--origin-px', 'nan,3'], '--origin-px must be 2'),
    (['--distance-m', '0.03', '--width', '0'], '--width'),
])
def test_every_bad_value_is_one_line_exit_2(tmp_path, capsys, extra, words):
    """No NaN calibration written, no traceback: the bad value is named, exit 2."""
    image = tmp_path / 'straight.png'
    cv2.imwrite(str(image), np.full((480, 640, 3), 128, np.uint8))
    out = tmp_path / 'c.yaml'
    argv = ['two-point', '--image', str(image), '--origin-px', '320,400', '--axis-px',
            '320,100', '-o', str(out)]
    # later options win: the extra ones replace the good values above
    err = _one_line_error(capsys, argv + extra, 2)
    assert words in err, err
    assert not out.exists()


def test_checkerboard_bad_square_is_one_line(tmp_path, capsys):
    image = tmp_path / 'board.png'
    cv2.imwrite(str(image), np.full((480, 640, 3), 128, np.uint8))
    for square in ('0', 'nan', '1e-300', '1e300'):
        err = _one_line_error(capsys, ['checkerboard', '--image', str(image), '--board', '9x6',
                                       '--square-m', square, '--origin-px', '320,400',
                                       '--axis-px', '320,100', '-o', str(tmp_path / 'c.yaml')],
                              2)
        assert '--square-m' in err


def test_axis_point_beyond_the_border_is_a_direction(tmp_path, capsys):
    """A straight tip out of view may still give the axis: the same calibration as a point
    on the axis inside the image, written either way (a negative coordinate is a value)."""
    cam = bench_camera(640, 480, centre_m=(0.0, 0.030))
    img = ManipulatorRenderer(cam, RenderStyle()).render(model_shapes()[0][1])
    cv2.imwrite(str(tmp_path / 'straight.png'), img)
    o, inside, beyond = cam.project(np.array([[0.0, 0.0, 0.005], [0.0, 0.0, 0.035],
                                              [0.0, 0.0, 0.090]]))
    assert beyond[1] < 0                       # above the image's top edge
    cals = []
    for axis, metres, form in ((inside, 0.030, 'split'), (beyond, 0.085, 'split'),
                               (beyond, 0.085, 'equals')):
        value = f'{axis[0]:.3f},{axis[1]:.3f}'
        args = ['--axis-px', value] if form == 'split' else [f'--axis-px={value}']
        out = tmp_path / f'{len(cals)}.yaml'
        assert main(['two-point', '--image', str(tmp_path / 'straight.png'), '--origin-px',
                     f'{o[0]:.3f},{o[1]:.3f}', *args, '--distance-m', str(metres),
                     '-o', str(out)]) == 0, capsys.readouterr().err
        cals.append(PlaneCalibration.load(out))
    probe = cam.project(np.array([[0.01, 0.0, 0.03]]))
    first = cals[0].pixels_to_plane(probe)[0]
    for cal in cals[1:]:
        assert cal.pixels_to_plane(probe)[0] == pytest.approx(first, abs=2e-5)


def test_negative_coordinates_parse_as_values():
    """``--axis-px -5,100`` is a value, not an unknown option (whichever way it is written)."""
    from scan_ros.cli.arguments import join_negative_values, value_options
    from scan_ros.cli.camera_calibrate import build_parser
    parser = build_parser()
    argv = ['two-point', '--origin-px', '320,400', '--axis-px', '-5,100', '--distance-m', '0.03',
            '--origin-z-m', '-0.001', '-o', 'c.yaml']
    args = parser.parse_args(join_negative_values(argv, value_options(parser)))
    assert args.axis_px == [-5.0, 100.0] and args.origin_z_m == -0.001

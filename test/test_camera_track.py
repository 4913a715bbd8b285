"""camera_track: offline tracking of images, folders and videos; one JSON line per frame."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from scan_ros.cli.camera_track import main
from scan_ros.config import config_path
from scan_ros.hardware.camera.render import ArcShape, ManipulatorRenderer, RenderStyle
from scan_ros.hardware.camera.sim import SimCameraConfig, sim_camera_model
from scan_ros.tracking.calibration import PlaneCalibration

ANGLES = (0.0, 60.0, -150.0)


@pytest.fixture
def bench(tmp_path):
    """A calibration file and a folder of rendered frames (640x480, red bead)."""
    cam = sim_camera_model(640, 480, SimCameraConfig())
    cal = tmp_path / 'cal.yaml'
    PlaneCalibration.from_camera_model(cam).save(cal)
    renderer = ManipulatorRenderer(cam, RenderStyle(marker='red', noise_std=3.0))
    folder = tmp_path / 'frames'
    folder.mkdir()
    truth = {}
    for i, deg in enumerate(ANGLES):
        shape = ArcShape(np.radians(deg))
        name = folder / f'frame_{i}.png'
        cv2.imwrite(str(name), renderer.render(shape, i))
        truth[str(name)] = shape.tip_position_m[[0, 2]]
    blank = folder / 'frame_9_empty.png'
    cv2.imwrite(str(blank), renderer.render_empty())
    return cam, cal, folder, truth, renderer


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, [json.loads(line) for line in out.splitlines()], err


def test_folder_one_json_line_per_image(bench, capsys, tmp_path):
    cam, cal, folder, truth, _ = bench
    overlay = tmp_path / 'overlay'
    code, lines, err = _run(capsys, ['--calibration', str(cal), '--set', 'marker_color=red',
                                     '--overlay', str(overlay), str(folder)])
    assert code == 0
    assert [ln['frame'] for ln in lines] == [0, 1, 2, 3]
    for ln in lines[:3]:
        assert set(ln) == {'input', 'frame', 'state', 'reason', 'tip_m', 'backbone_m',
                           'confidence', 'ms'}
        assert ln['state'] == 'tracking' and ln['reason'] == ''
        assert np.linalg.norm(np.array(ln['tip_m']) - truth[ln['input']]) < 0.1e-3
        assert len(ln['backbone_m']) == 39 and ln['backbone_m'][0] == [0.0, 0.005]
        assert 0.0 < ln['confidence'] <= 1.0 and ln['ms'] > 0
    empty = lines[3]
    assert empty['state'] == 'lost' and empty['tip_m'] is None and empty['backbone_m'] is None
    assert 'base point' in empty['reason']
    assert err.count('\n') == 1 and '3/4 frames tracked (75.0 %)' in err and 'ms per frame' in err
    assert 'lost: manipulator not found at the base point (1)' in err
    written = sorted(p.name for p in overlay.iterdir())
    assert written == ['frame_0.png', 'frame_1.png', 'frame_2.png', 'frame_9_empty.png']
    assert cv2.imread(str(overlay / 'frame_1.png')).shape == (480, 640, 3)


def test_video_is_tracked_like_the_camera(bench, capsys, tmp_path):
    """A video goes through camera_node's temporal checks: a new track is confirmed first."""
    cam, cal, _, _, renderer = bench
    shape = ArcShape(np.radians(90))
    video = tmp_path / 'run.avi'
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*'MJPG'), 30.0, (640, 480))
    assert writer.isOpened()
    for i in range(5):
        writer.write(renderer.render(shape, i))
    writer.release()
    code, lines, err = _run(capsys, ['--calibration', str(cal), '--set', 'marker_color=red',
                                     '--set', 'confirm_frames=3', str(video)])
    assert code == 0 and len(lines) == 5
    assert [ln['state'] for ln in lines] == ['acquiring', 'acquiring', 'tracking', 'tracking',
                                             'tracking']
    assert lines[0]['tip_m'] is None and 'confirming' in lines[0]['reason']
    tip = np.array(lines[-1]['tip_m'])
    assert np.linalg.norm(tip - shape.tip_position_m[[0, 2]]) < 0.2e-3   # MJPG artefacts
    assert '3/5 frames tracked' in err


def test_parameters_come_from_the_camera_node_section(bench, capsys, tmp_path):
    cam, cal, folder, truth, _ = bench
    params = tmp_path / 'params.yaml'
    params.write_text('/**/camera_node:\n  ros__parameters:\n    source: file\n'
                      '    marker_color: red\n    manipulator_length_m: 0.030\n')
    code, lines, _ = _run(capsys, ['--calibration', str(cal), '--params-file', str(params),
                                   str(folder / 'frame_1.png')])
    assert code == 0 and lines[0]['state'] == 'lost' and 'expected 30.00' in lines[0]['reason']
    # --set wins over the file
    code, lines, _ = _run(capsys, ['--calibration', str(cal), '--params-file', str(params),
                                   '--set', 'manipulator_length_m=0.038',
                                   str(folder / 'frame_1.png')])
    assert code == 0 and lines[0]['state'] == 'tracking'
    # the shipped rig files load
    code, _, _ = _run(capsys, ['--calibration', str(cal), '--params-file',
                               str(config_path('real_rig.yaml')), str(folder / 'frame_0.png')])
    assert code == 0


@pytest.mark.parametrize('extra, words', [
    (['--set', 'step_m=nan'], 'step_m'),
    (['--set', 'step_m=1e300'], 'above the maximum'),
    (['--set', 'confirm_frames=two'], 'expected an integer'),
    (['--set', 'marker_color=purple'], 'marker_color'),
    (['--set', 'source=v4l2'], 'not a tracking parameter'),
    (['--set', 'step_m'], 'NAME=VALUE'),
])
def test_bad_parameters_are_one_line_exit_2(bench, capsys, extra, words):
    cam, cal, folder, _, _ = bench
    code, lines, err = _run(capsys, ['--calibration', str(cal), *extra, str(folder)])
    assert code == 2 and not lines
    assert err.startswith('camera_track: error: ') and err.count('\n') == 1 and words in err


def test_bad_inputs_are_one_line_exit_2(bench, capsys, tmp_path):
    cam, cal, folder, _, _ = bench
    empty = tmp_path / 'empty'
    empty.mkdir()
    small = tmp_path / 'small.png'
    cv2.imwrite(str(small), np.zeros((100, 120, 3), np.uint8))
    junk = tmp_path / 'junk.png'
    junk.write_bytes(b'not a png')
    bad_cal = tmp_path / 'bad.yaml'
    bad_cal.write_text('homography: [1, 2]\n')
    cases = [
        (['--calibration', str(cal), str(tmp_path / 'missing.png')], 'no such file'),
        (['--calibration', str(cal), str(empty)], 'holds no images'),
        (['--calibration', str(cal), str(small)], '120x100 but the calibration is for 640x480'),
        (['--calibration', str(cal), str(junk)], 'not an image OpenCV can read'),
        (['--calibration', str(tmp_path / 'nocal.yaml'), str(folder)], 'no such file'),
        (['--calibration', str(bad_cal), str(folder)], 'bad.yaml'),
        (['--calibration', str(cal)], 'INPUT'),
    ]
    for argv, words in cases:
        code, _, err = _run(capsys, argv)
        assert code == 2, (argv, err)
        assert err.startswith('camera_track: error: ') and err.count('\n') == 1, err
        assert words in err, err


def test_console_script_has_no_traceback(tmp_path):
    exe = shutil.which('camera_track')
    cmd = [exe] if exe else [sys.executable, '-m', 'scan_ros.cli.camera_track']
    proc = subprocess.run([*cmd, '--calibration', str(tmp_path / 'c.yaml'),
                           str(tmp_path / 'none.png')], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ))
    assert proc.returncode == 2
    assert proc.stderr.count('\n') == 1 and 'Traceback' not in proc.stderr

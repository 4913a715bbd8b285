"""Tip and backbone tracking on rendered frames with known ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from camera_scenes import centreline_distance, model_shapes, setup

from scan_ros.hardware.camera.render import ArcShape, Occluder
from scan_ros.tracking.calibration import CameraModel

BG = (200, 204, 206)


def _track_all(marker: str) -> list[tuple[str, float, float, float]]:
    renderer, tracker = setup(marker)
    rows = []
    for i, (label, shape) in enumerate(model_shapes()):
        res = tracker.measure(renderer.render(shape, i))
        assert res.ok, f'{label} ({np.degrees(shape.bending_angle_rad):.0f} deg): {res.reason}'
        err = np.linalg.norm(res.tip_m - shape.tip_position_m)
        rows.append((label, float(np.degrees(shape.bending_angle_rad)), err,
                     centreline_distance(res.backbone_m, shape)))
    return rows


def _report(title: str, rows) -> None:
    print(f'\n{title}: tip error [mm] / worst backbone point off the centreline [mm]')
    for label, deg, err, off in rows:
        print(f'  {label:15s} {deg:7.1f} deg  tip {1000 * err:6.3f}  backbone {1000 * off:6.3f}')
    errs = np.array([r[2] for r in rows]) * 1000
    print(f'  mean {errs.mean():.3f} mm, max {errs.max():.3f} mm over {len(rows)} shapes')


@pytest.mark.parametrize('marker', ['none', 'red'])
def test_accuracy_over_the_model_range(marker):
    rows = _track_all(marker)
    _report(f'model shapes, marker {marker}', rows)
    angles = [r[1] for r in rows]
    assert min(angles) < -180 and max(angles) > 180   # both directions, past 180 deg
    limit = 0.15e-3 if marker == 'none' else 0.05e-3
    assert max(r[2] for r in rows) < limit
    assert max(r[3] for r in rows) < 0.15e-3


@pytest.mark.parametrize('marker', ['none', 'green'])
def test_constant_curvature_arcs_to_270_degrees(marker):
    renderer, tracker = setup(marker, 640, 480)
    rows = []
    for i, deg in enumerate(range(-270, 271, 30)):
        shape = ArcShape(np.radians(deg))
        res = tracker.measure(renderer.render(shape, i))
        assert res.ok, f'{deg} deg: {res.reason}'
        rows.append((f'arc {deg}', float(deg), np.linalg.norm(res.tip_m - shape.tip_position_m),
                     centreline_distance(res.backbone_m, shape)))
        assert res.length_m == pytest.approx(0.038, abs=0.0005)
    _report(f'arcs at 640x480, marker {marker}', rows)
    # markerless, the tip is the fitted centreline's point at the known length; on this
    # renderer its error grows with the bend (about 0.15 mm at 180 deg, 0.34 mm at 270 deg,
    # past the manipulator's 215 deg): a broken walk or fit is millimetres off
    limit = 0.4e-3 if marker == 'none' else 0.06e-3
    assert max(r[2] for r in rows if abs(r[1]) <= 180) < (0.2e-3 if marker == 'none' else limit)
    assert max(r[2] for r in rows) < limit


@pytest.mark.parametrize('marker', ['none', 'red'])
def test_repeatability_on_a_still_noisy_sequence(marker):
    renderer, tracker = setup(marker, style=dict(noise_std=6.0, lighting_variation=0.15,
                                                 lighting_period_frames=10))
    shape = model_shapes()[4][1]
    tips = []
    for i in range(30):
        res = tracker.track(renderer.render(shape, i), stamp_s=i / 30.0)
        assert res.ok, res.reason
        tips.append(res.tip_m)
    tips = np.array(tips)
    spread = np.linalg.norm(tips - tips.mean(axis=0), axis=1)
    print(f'\nrepeatability ({marker}): std {1000 * spread.std():.4f} mm, '
          f'max deviation {1000 * spread.max():.4f} mm over 30 frames')
    assert spread.max() < 0.1e-3


def test_oblique_view_and_lens_distortion():
    cam = CameraModel.looking_at_plane(1280, 720, 0.12, 0.25, centre_m=(0.0, 0.019),
                                       tilt_rad=(0.35, -0.2), roll_rad=0.1,
                                       dist_coeffs=[-0.12, 0.05, 0.0, 0.0, 0.0])
    for marker in ('none', 'blue'):
        renderer, tracker = setup(marker, camera=cam)
        for label, shape in model_shapes()[::3]:
            res = tracker.measure(renderer.render(shape))
            assert res.ok, f'{label}: {res.reason}'
            assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3, label


def test_bright_manipulator_on_dark_background():
    renderer, tracker = setup('none', 640, 480, style=dict(
        background_bgr=(40, 40, 45), tube_bgr=(190, 192, 195), highlight_bgr=(230, 230, 230),
        disk_bgr=(175, 177, 180), notch_bgr=(150, 150, 150), base_bgr=(120, 120, 120)),
        tracker=dict(foreground='bright'))
    shape = ArcShape(np.radians(150))
    res = tracker.measure(renderer.render(shape))
    assert res.ok, res.reason
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3


def test_grey_frames_are_tracked_like_colour_ones():
    """A monochrome camera's 8-bit frames: the walks, the end check and the arc walks read
    one channel (the end check once failed on them with an IndexError)."""
    renderer, tracker = setup('none', 640, 480)
    for i, deg in enumerate((-150, -60, 30, 120, 200)):
        shape = ArcShape(np.radians(deg))
        grey = cv2.cvtColor(renderer.render(shape, i), cv2.COLOR_BGR2GRAY)
        res = tracker.measure(grey)
        assert res.ok, f'{deg} deg: {res.reason}'
        assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3, deg
        for walk in tracker.arc_walks:
            arc = tracker._from_trace(grey, walk.trace(grey, tracker.base_px,
                                                       tracker.direction_px), confirm_tip=True)
            assert not arc.ok or np.linalg.norm(arc.tip_m - shape.tip_position_m) < 0.2e-3


# ----------------------------------------------------------------------------- occlusion

def _band(z0: float, z1: float, x0: float = -0.05, x1: float = 0.05, bgr=BG) -> Occluder:
    return Occluder(np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]]), bgr)


@pytest.mark.parametrize('marker', ['none', 'red'])
@pytest.mark.parametrize('bgr', [BG, (30, 30, 30)], ids=['background-like', 'dark'])
def test_partial_occlusion_of_the_backbone_is_bridged(marker, bgr):
    renderer, tracker = setup(marker, 640, 480)
    shape = ArcShape(np.radians(60))           # the band hides about 3 mm of the backbone
    res = tracker.measure(renderer.render(shape, occluders=[_band(0.016, 0.019, bgr=bgr)]))
    assert res.ok, res.reason
    assert res.bridged_m > 0.001
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3


def test_marker_beyond_max_gap_is_not_trusted():
    renderer, tracker = setup('red', 640, 480)
    shape = ArcShape(np.radians(100))
    # hide 12 mm of the middle: longer than max_gap_m, so the walk ends 20 mm before the
    # bead; a red thing that far away is not known to be the tip (and a walk that saw too
    # little of the tube to fit its centreline is not trusted before the marker is looked at)
    res = tracker.measure(renderer.render(shape, occluders=[_band(0.014, 0.028, -0.05, 0.012)]))
    assert not res.ok and res.tip_m is None
    assert 'max_gap_m' in res.reason or 'seen only' in res.reason


def test_marker_within_max_gap_of_the_traced_end():
    renderer, tracker = setup('red', 640, 480)
    shape = ArcShape(np.radians(20))
    tip = shape.tip_position_m
    # hide about 5 mm of backbone up to the bead (less than max_gap_m 8 mm)
    hide = Occluder(np.array([[-0.05, tip[2] - 0.007], [0.05, tip[2] - 0.007],
                              [0.05, tip[2] - 0.0018], [-0.05, tip[2] - 0.0018]]), BG)
    res = tracker.measure(renderer.render(shape, occluders=[hide]))
    assert res.ok, res.reason
    # bridged, or short of the marker by less than max_gap_m: trusted either way
    assert res.bridged_m > 0.003 or 0.001 < res.extra['marker_gap_m'] < 0.008
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.1e-3


@pytest.mark.parametrize('marker', ['none', 'red'])
def test_hidden_tip_is_lost_not_guessed(marker):
    renderer, tracker = setup(marker, 640, 480)
    shape = ArcShape(np.radians(90))
    tip = shape.tip_position_m
    hide = Occluder(np.array([[tip[0] - 0.004, tip[2] - 0.006], [tip[0] + 0.006, tip[2] - 0.006],
                              [tip[0] + 0.006, tip[2] + 0.006], [tip[0] - 0.004, tip[2] + 0.006]]),
                    BG)
    for i in range(3):
        res = tracker.track(renderer.render(shape, i, occluders=[hide]), stamp_s=i * 0.03)
        assert not res.ok and res.state == 'lost'
        assert res.tip_m is None and res.backbone_m is None
    print(f'\nhidden tip ({marker}): {res.reason}')
    assert res.reason


def test_occluder_crossing_the_tip_end_is_not_a_tip():
    """An edge cutting the tube obliquely near its end must not pass as the end face."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(0.0)
    cut = Occluder(np.array([[-0.01, 0.0415], [0.01, 0.0395], [0.01, 0.06], [-0.01, 0.06]]), BG)
    res = tracker.measure(renderer.render(shape, occluders=[cut]))
    assert not res.ok and res.tip_m is None


def test_partly_hidden_marker_is_not_trusted():
    renderer, tracker = setup('red', 640, 480)
    shape = ArcShape(0.0)
    # cover the upper 60 % of the bead (and the tube end)
    cover = _band(shape.tip_position_m[2] - 0.0003, 0.06, -0.01, 0.01)
    res = tracker.measure(renderer.render(shape, occluders=[cover]))
    assert not res.ok
    assert 'marker' in res.reason


def test_empty_frame_and_bad_frames():
    renderer, tracker = setup('none', 640, 480)
    res = tracker.track(renderer.render_empty(), stamp_s=0.0)
    assert not res.ok and res.tip_m is None and 'base point' in res.reason
    res = tracker.measure(np.zeros((100, 100, 3), np.uint8))
    assert not res.ok and '100x100' in res.reason
    res = tracker.measure(np.zeros((480, 640, 3), np.float32))
    assert not res.ok and '8-bit' in res.reason
    _, marker_tracker = setup('red', 640, 480)
    res = marker_tracker.measure(np.zeros((480, 640), np.uint8))
    assert not res.ok and 'colour' in res.reason


def test_red_distractor_elsewhere_does_not_take_the_tip():
    renderer, tracker = setup('red', 640, 480)
    shape = ArcShape(np.radians(45))
    blob = Occluder(np.array([[-0.04, 0.04], [-0.034, 0.04], [-0.034, 0.046], [-0.04, 0.046]]),
                    (40, 40, 210))
    res = tracker.measure(renderer.render(shape, occluders=[blob]))
    assert res.ok, res.reason
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.05e-3


def test_jumps_are_confirmed_before_they_are_reported():
    renderer, tracker = setup('red', 640, 480, tracker=dict(confirm_frames=3))
    a, b = ArcShape(0.2), ArcShape(2.5)
    frames = [renderer.render(a, i) for i in range(2)] + [renderer.render(b, i) for i in range(4)]
    states = [tracker.track(f, stamp_s=0.033 * i) for i, f in enumerate(frames)]
    # a new track needs 3 agreeing frames, so the first two frames are not reported either
    assert [s.ok for s in states] == [False, False, False, False, True, True]
    assert states[2].state == 'acquiring'
    assert np.linalg.norm(states[4].tip_m - b.tip_position_m) < 0.1e-3
    # a single wild frame in a steady track is rejected, and the track resumes
    steady = [renderer.render(b, 10 + i) for i in range(3)]
    wild = renderer.render(a, 20)
    seq = [tracker.track(f, stamp_s=1.0 + 0.033 * i)
           for i, f in enumerate([steady[0], wild, steady[1], steady[2]])]
    assert [s.ok for s in seq] == [True, False, True, True]
    assert 'jump' in seq[1].reason

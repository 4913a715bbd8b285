"""Tracker behaviours the bench needs beyond clean frames: painted dots, either polarity,
colour-only contrast, cast shadows, cables across or beside the tube, the image border,
confidence. Scenes from the simulated camera's renderer with things added around the tube;
the realistic validation set (test_camera_realistic.py) varies far more."""

from __future__ import annotations

import numpy as np
import pytest
from camera_scenes import bench_camera, centreline_distance, setup

from scan_ros.hardware.camera.render import ArcShape, Occluder, centreline

BG = (200, 204, 206)
ARCS = (-200, -120, -45, 0, 30, 90, 160, 215)


def _err(res, shape) -> float:
    return float(np.linalg.norm(res.tip_m - shape.tip_position_m))


def _outline_xz(shape, shift_xz=(0.0, 0.0), widen=1.0) -> np.ndarray:
    """The tube's silhouette in the plane (x, z), shifted (a shadow on the table)."""
    pts, tan = centreline(shape.frames)
    n = np.cross(tan, [0.0, 1.0, 0.0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r = 0.0016 * widen
    ring = np.concatenate([pts + r * n, (pts - r * n)[::-1]])[:, [0, 2]]
    return ring + np.asarray(shift_xz)


def _band(p0, p1, width_m) -> np.ndarray:
    """A straight strip (a cable, a ruler's edge) from p0 to p1 in the plane."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = np.array([-d[1], d[0]]) * width_m / 2
    return np.array([p0 + n, p1 + n, p1 - n, p0 - n])


def test_painted_dot_marker_tip_along_the_fitted_backbone():
    """A 2 mm dot painted 1 mm behind the tip: the tip is 1 mm on along the backbone's
    tangent from the dot's centre (a chord to the nearest walk point was 0.15 mm off)."""
    renderer, tracker = setup('red', 1280, 720, style=dict(
        marker_diameter_m=0.002, marker_offset_m=-0.001), tracker=dict(
        marker_diameter_m=0.002, marker_offset_m=-0.001))
    errs = []
    for i, deg in enumerate(ARCS):
        shape = ArcShape(np.radians(deg))
        res = tracker.measure(renderer.render(shape, i))
        assert res.ok, f'{deg} deg: {res.reason}'
        errs.append(_err(res, shape))
    print(f'\npainted dot: tip error mean {1e3 * np.mean(errs):.3f} max {1e3 * max(errs):.3f} mm')
    assert max(errs) < 0.08e-3


def test_markerless_tip_is_the_tube_end_not_the_dot_edge():
    renderer, tracker = setup('none', 1280, 720, style=dict(
        marker='red', marker_diameter_m=0.002, marker_offset_m=-0.001))
    for i, deg in enumerate(ARCS):
        shape = ArcShape(np.radians(deg))
        res = tracker.measure(renderer.render(shape, i))
        assert res.ok, f'{deg} deg: {res.reason}'
        # the dot's edge would be 0.7 mm short; the tip from the fitted centreline is off by
        # up to 0.17 mm at 200 deg on this renderer (its error grows with the bend)
        assert _err(res, shape) < (0.1e-3 if abs(deg) <= 150 else 0.2e-3), deg


@pytest.mark.parametrize('tube, background', [
    ((225, 228, 230), (40, 40, 45)),        # a bright tube on dark cloth
    ((30, 175, 255), (180, 180, 180)),      # amber on grey: colour contrast only
    ((190, 90, 30), (200, 204, 206)),       # blue on the light table
    ((25, 25, 28), (60, 62, 64)),           # black on dark grey, little contrast
], ids=['bright-on-dark', 'amber-same-grey', 'blue', 'black-on-dark'])
def test_either_polarity_and_colour_contrast_by_default(tube, background):
    renderer, tracker = setup('none', 1280, 720, style=dict(
        background_bgr=background, tube_bgr=tube, highlight_bgr=tube, disk_bgr=tube,
        notch_bgr=tube, base_bgr=(90, 90, 90), lighting_variation=0.0))
    assert tracker.cfg.foreground == 'auto'
    for i, deg in enumerate((-150, 20, 110)):
        shape = ArcShape(np.radians(deg))
        res = tracker.measure(renderer.render(shape, i))
        assert res.ok, f'{deg} deg: {res.reason}'
        assert _err(res, shape) < 0.1e-3


@pytest.mark.parametrize('tube', [(78, 80, 84), (235, 238, 240)], ids=['dark', 'white'])
@pytest.mark.parametrize('marker', ['none', 'red'])
def test_cast_shadow_beside_the_tube(tube, marker):
    """A shadow on the table touching the tube: wider together, and beside the walk."""
    renderer, tracker = setup(marker, 1280, 720, style=dict(
        tube_bgr=tube, highlight_bgr=tube, disk_bgr=tube, notch_bgr=tube,
        background_bgr=(190, 192, 194)))
    for i, deg in enumerate((-120, 0, 70, 180)):
        shape = ArcShape(np.radians(deg))
        shadow = Occluder(_outline_xz(shape, (0.0022, -0.0012)), (110, 112, 114), behind=True)
        res = tracker.measure(renderer.render(shape, i, occluders=[shadow]))
        assert res.ok, f'{deg} deg: {res.reason}'
        # up to 180 deg: the centreline's tip error grows with the bend on this renderer
        assert _err(res, shape) < (0.1e-3 if abs(deg) < 180 else 0.15e-3), deg


@pytest.mark.parametrize('marker', ['none', 'red'])
def test_cable_across_the_tube_does_not_divert_the_walk(marker):
    renderer, tracker = setup(marker, 1280, 720)
    shape = ArcShape(np.radians(80))
    # a 0.8 mm dark cable across the middle of the tube, in front of it
    cable = Occluder(_band((-0.02, 0.012), (0.03, 0.030), 0.0008), (30, 30, 32))
    res = tracker.measure(renderer.render(shape, occluders=[cable]))
    assert res.ok, res.reason
    assert _err(res, shape) < 0.1e-3
    assert centreline_distance(res.backbone_m, shape) < 0.2e-3    # never onto the cable


def test_cable_beside_the_tube_does_not_divert_the_walk():
    renderer, tracker = setup('none', 1280, 720)
    shape = ArcShape(np.radians(40))
    # a dark 1.5 mm cable lying on the table, touching the tube's side near the base and
    # running off at a slant
    cable = Occluder(_band((-0.0024, 0.004), (-0.012, 0.05), 0.0015), (35, 35, 38),
                     behind=True)
    res = tracker.measure(renderer.render(shape, occluders=[cable]))
    assert res.ok, res.reason
    assert _err(res, shape) < 0.1e-3


def test_tip_close_to_the_image_border():
    """The tube ends 1.2 mm (in the plane) from the border: still tracked; cut by it: lost."""
    shape = ArcShape(np.radians(90))
    tip = shape.tip_position_m
    for gap_m, tracked in ((0.0012, True), (-0.001, False)):
        # the image's right edge at the tip's x plus the gap (the tube end faces +x)
        cam = bench_camera(1280, 720, centre_m=(tip[0] + gap_m - 0.06, 0.019))
        renderer, tracker = setup('none', camera=cam)
        res = tracker.measure(renderer.render(shape))
        assert res.ok == tracked, (gap_m, res.reason)
        if tracked:
            assert _err(res, shape) < 0.1e-3
        else:
            assert res.tip_m is None and 'border' in res.reason


def test_confidence_reports_the_weakest_evidence():
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(60))
    clean = tracker.measure(renderer.render(shape))
    assert clean.ok and 0.5 < clean.confidence <= 1.0
    assert set(clean.factors) >= {'edge_contrast', 'width_steadiness', 'seen', 'fit',
                                  'end_seen', 'end_position', 'end_contrast'}
    # a band hides 3 mm of the backbone: bridged, so less of the tube was seen
    band = Occluder(np.array([[-0.05, 0.016], [0.05, 0.016], [0.05, 0.019], [-0.05, 0.019]]),
                    BG)
    hidden = tracker.measure(renderer.render(shape, occluders=[band]))
    assert hidden.ok and hidden.factors['seen'] < clean.factors['seen'] == 1.0
    assert hidden.confidence <= hidden.factors['seen']
    _, strict = setup('none', 640, 480, tracker=dict(min_confidence=0.99))
    res = strict.measure(renderer.render(shape, occluders=[band]))
    assert not res.ok and res.tip_m is None and 'confidence' in res.reason

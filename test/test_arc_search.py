"""The arc-search walks (scan_ros.tracking.arc_search) and how the tracker trusts them."""

from __future__ import annotations

import numpy as np
import pytest
from camera_scenes import centreline_distance, setup

from scan_ros.hardware.camera.render import ArcShape, Occluder
from scan_ros.hardware.camera.scene import dataset
from scan_ros.tracking.arc_search import CENTRES, ArcSearchTracer
from scan_ros.tracking.tracer import Trace
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig

BG = (200, 204, 206)


def _arc_result(tracker: BackboneTracker, image: np.ndarray, centre: str):
    walk = tracker.arc_walks[CENTRES.index(centre)]
    return tracker._from_trace(image, walk.trace(image, tracker.base_px, tracker.direction_px),
                               confirm_tip=True)


@pytest.mark.parametrize('centre', CENTRES)
def test_each_arc_walk_alone_follows_bends_both_ways(centre):
    renderer, tracker = setup('none', 640, 480)
    for i, deg in enumerate(range(-210, 211, 60)):
        shape = ArcShape(np.radians(deg))
        res = _arc_result(tracker, renderer.render(shape, i), centre)
        assert res.ok, f'{deg} deg: {res.reason}'
        assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3, deg
        assert centreline_distance(res.backbone_m, shape) < 0.2e-3, deg


@pytest.mark.parametrize('centre', CENTRES)
def test_an_arc_walk_bridges_a_band_across_the_tube_or_says_it_is_lost(centre):
    """The edge-centred walk coasts over a dark band across the tube and picks the tube up
    behind it; the band-centred one (tried after it) may lose the length there, and then
    the checks must say so: never a tip off the tube."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(60))
    band = Occluder(np.array([[-0.05, 0.016], [0.05, 0.016], [0.05, 0.019], [-0.05, 0.019]]),
                    (30, 30, 30))
    res = _arc_result(tracker, renderer.render(shape, occluders=[band]), centre)
    if centre == 'edges':
        assert res.ok, res.reason
        assert res.bridged_m > 0.001
    if res.ok:
        assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3
    else:
        assert res.tip_m is None and res.reason


def test_an_arc_result_whose_curve_leaves_the_tube_at_the_tip_is_lost():
    """The arc walks' tips must be found on the tube's axis by cross profiles: points that
    drift off the tube over the last few millimetres bend the fitted curve out of it."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(90))
    image = renderer.render(shape, 0)
    trace = tracker.arc_walks[0].trace(image, tracker.base_px, tracker.direction_px)
    good = tracker._from_trace(image, trace, confirm_tip=True)
    assert good.ok, good.reason
    pts = trace.points_px.copy()
    n = len(pts)
    tangent = np.gradient(pts, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    start = int(0.85 * n)              # the last 15 % drift sideways, up to half a diameter
    ramp = np.clip((np.arange(n) - start) / (n - 1 - start), 0.0, 1.0)
    pts += (0.5 * tracker.tracer.p.diameter_px * ramp ** 2)[:, None] * normal
    drifted = Trace(pts, trace.measured, trace.kinds, stop=trace.stop,
                    contrasts=trace.contrasts)
    res = tracker._from_trace(image, drifted, confirm_tip=True)
    assert not res.ok and res.tip_m is None
    assert res.reason == 'the tube is not found on the fitted axis at the tip'


def test_a_realistic_frame_the_profile_walks_lose_is_tracked_by_the_arc_walks(tmp_path):
    """An amber tube on a table with an edge behind it (the realistic set's tune split):
    both profile walks lose it, an arc walk follows it to the tip. (If a profile walk learns
    this frame, choose another one of the set that they lose.)"""
    case = next(dataset.cases('tune', tmp_path, frames_per_setup=1, only='t13'))
    assert case.marker_kind == 'none'
    tracker = BackboneTracker(case.calibration,
                              TrackerConfig(foreground=case.tracker['foreground']))
    for walk in tracker.walks:
        alone = tracker._from_trace(case.image, walk.trace(case.image, tracker.base_px,
                                                           tracker.direction_px))
        assert not alone.ok
    res = tracker.measure(case.image)
    assert res.ok, res.reason
    error = np.linalg.norm(res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m']))
    assert error < 0.3e-3


def test_an_unknown_centre_is_refused():
    _, tracker = setup('none', 640, 480)
    with pytest.raises(ValueError, match='centre must be one of'):
        ArcSearchTracer(tracker.tracer.p, 'middle')

"""The whole-curve fit (scan_ros.tracking.curve_search) and how the tracker trusts it."""

from __future__ import annotations

import numpy as np
import pytest
from camera_scenes import centreline_distance, setup

from scan_ros.hardware.camera.render import ArcShape, Occluder
from scan_ros.hardware.camera.scene import dataset
from scan_ros.tracking.tracer import Trace
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig

BG = (200, 204, 206)


def _fitted_points(tracker: BackboneTracker, image: np.ndarray) -> np.ndarray:
    search = tracker.curve_search
    pts, _ = search.curves(search.fit(image)[None])
    xz = pts[0, :search.tube]
    return np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])


@pytest.mark.parametrize('deg', [-210, -120, -45, 0, 60, 150, 215])
def test_the_fit_alone_finds_the_whole_tube_bent_either_way(deg):
    """No walk involved: the curve of the manipulator's length that looks most like the
    tube lies on it (within a quarter of the diameter) from the base to the tip."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(deg))
    pts = _fitted_points(tracker, renderer.render(shape, 0))
    d = tracker.cfg.manipulator_diameter_m
    assert centreline_distance(pts, shape) < 0.25 * d
    assert np.linalg.norm(pts[-1] - shape.tip_position_m) < 0.25 * d


def test_its_traces_pass_the_tracker_checks_on_a_clean_frame():
    """Each trace the fit gives is a walk's trace the tracker fits and confirms like an
    arc walk's, with the tip where it is."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(100))
    image = renderer.render(shape, 0)
    res = tracker._by_whole_curve(image)
    assert res is not None and res.ok, res and res.reason
    assert res.extra['walk'] == 'whole_curve'
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3


class _Fixed:
    """A walk that always returns the same trace."""

    def __init__(self, trace: Trace) -> None:
        self._trace = trace

    def trace(self, image, base_px, direction_px) -> Trace:
        return self._trace


def test_when_the_walks_reach_two_places_the_fit_finds_the_tip():
    """Both profile walks' curves leave the tube sideways at the tip, one each way, and
    the arc walks find nothing: the profile walks' tips are not confirmed, and the
    whole-curve fit's confirmed tip is taken (with the stage off, the frame is lost)."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(90))
    image = renderer.render(shape, 0)
    trace = tracker.tracer.trace(image, tracker.base_px, tracker.direction_px)
    pts = trace.points_px
    tangent = np.gradient(pts, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    n = len(pts)
    ramp = np.clip((np.arange(n) - int(0.85 * n)) / (n - 1 - int(0.85 * n)), 0.0, 1.0)
    push = (0.6 * tracker.tracer.p.diameter_px * ramp ** 2)[:, None] * normal
    tracker.walks = tuple(_Fixed(Trace(pts + sign * push, trace.measured, trace.kinds,
                                       stop=trace.stop, contrasts=trace.contrasts))
                          for sign in (1.0, -1.0))
    tracker.arc_walks = ()
    res = tracker.measure(image)
    assert res.ok, res.reason
    assert res.extra['walk'] == 'whole_curve'
    assert np.linalg.norm(res.tip_m - shape.tip_position_m) < 0.2e-3
    tracker.cfg.whole_curve_fit = False
    lost = tracker.measure(image)
    assert not lost.ok and lost.reason.startswith('the tip is not confirmed')


def test_the_fits_end_face_must_lie_closer_to_its_length_than_a_walks():
    """The fit's tip is taken only with the end face seen within WHOLE_END of
    end_tolerance_m of where the length puts it: with no room at all, the clean frame's
    fit is refused although every other check passes it."""
    renderer, tracker = setup('none', 640, 480)
    image = renderer.render(ArcShape(np.radians(100)), 0)
    res = tracker._by_whole_curve(image)
    assert res is not None and abs(res.extra['end_offset_m']) > 0
    tracker.WHOLE_END = 0.0
    assert tracker._by_whole_curve(image) is None


def test_the_fit_must_have_seen_the_tube_nearly_all_along():
    """A band of the background's colour hides 8 mm of the tube half way: the fit bridges
    it and would pass every other check, but a fit that had to coast over half of
    max_gap_m is refused (WHOLE_SEEN)."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(40))
    band = Occluder(np.array([[-0.05, 0.019], [0.05, 0.019], [0.05, 0.027], [-0.05, 0.027]]),
                    BG)
    image = renderer.render(shape, occluders=[band])
    assert tracker._by_whole_curve(image) is None
    tracker.WHOLE_SEEN = 0.0
    res = tracker._by_whole_curve(image)
    assert res is not None and res.factors['seen'] < 0.5


def test_whole_curve_fit_false_switches_the_stage_off():
    renderer, tracker = setup('none', 640, 480, tracker={'whole_curve_fit': False})
    assert tracker._by_whole_curve(renderer.render(ArcShape(np.radians(100)), 0)) is None


def test_the_fit_refuses_a_tube_whose_tip_is_hidden():
    """The last 6 mm covered by something of the background's colour: the curve of the
    known length would end on the cover, and the end check must say the tube stops short;
    the frame is lost, never a tip on the cover."""
    renderer, tracker = setup('none', 640, 480)
    shape = ArcShape(np.radians(30))
    tip = shape.tip_position_m[[0, 2]]
    cover = Occluder(np.array([[-0.05, tip[1] - 0.005], [0.05, tip[1] - 0.005],
                               [0.05, tip[1] + 0.01], [-0.05, tip[1] + 0.01]]), BG)
    image = renderer.render(shape, occluders=[cover])
    assert tracker._by_whole_curve(image) is None
    res = tracker.measure(image)
    assert not res.ok and res.tip_m is None and res.reason


def test_the_fit_refuses_a_frame_without_the_tube():
    _, tracker = setup('none', 640, 480)
    image = np.full((480, 640, 3), BG, np.uint8)
    assert tracker._by_whole_curve(image) is None
    assert not tracker.measure(image).ok


def test_frames_a_walk_tracks_never_run_the_fit(monkeypatch):
    """The fit is the last stage: a clean frame does not pay for it."""
    renderer, tracker = setup('none', 640, 480)

    def refuse(image):
        raise AssertionError('the whole-curve fit ran on a clean frame')

    monkeypatch.setattr(tracker.curve_search, 'traces', refuse)
    for i, deg in enumerate((-150, 0, 90)):
        assert tracker.measure(renderer.render(ArcShape(np.radians(deg)), i)).ok


def test_with_a_marker_the_fit_is_not_tried():
    renderer, tracker = setup('red', 640, 480)
    image = renderer.render(ArcShape(np.radians(60)), 0)
    assert tracker._by_whole_curve(image) is None


def test_a_realistic_frame_every_walk_loses_is_tracked_by_the_fit(tmp_path):
    """A white tube on light wood (the realistic set's tune split, frame 3 of t07): the
    profile walks and the arc walks all stop a few millimetres up the tube, the whole-curve
    fit finds it to the tip. (If a walk learns this frame, choose another one the walks
    lose.)"""
    case = list(dataset.cases('tune', tmp_path, frames_per_setup=4, only='t07'))[-1]
    assert case.index == 3 and case.marker_kind in ('none', 'dot')
    tracker = BackboneTracker(case.calibration,
                              TrackerConfig(foreground=case.tracker['foreground']))
    image = case.image
    for walk in (*tracker.walks, *tracker.arc_walks):
        alone = tracker._from_trace(image, walk.trace(image, tracker.base_px,
                                                      tracker.direction_px))
        assert not tracker._arc_confirmed(alone)
    res = tracker.measure(image)
    assert res.ok, res.reason
    assert res.extra.get('walk') == 'whole_curve'
    error = np.linalg.norm(res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m']))
    assert error < 0.5e-3

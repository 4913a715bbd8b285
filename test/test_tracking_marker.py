"""Where a tip marker's seen centre lies, and the tip the tracker takes from it.

A ball on the tube's end shows a disc with the cap behind the end face hidden by the tube
(its seen centroid lies past its centre); a dot painted on the tube's side facing the
camera is seen a tube radius nearer the camera than the bending plane (parallax). Both
are checked as geometry and on frames of the realistic renderer (its truth is the marker's
centre on the axis), where the uncorrected centre (``marker_shape: flat``) puts the tip
0.15 - 0.2 mm too far along the tube.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import pytest

from scan_ros.hardware.camera.scene import dataset, splits
from scan_ros.hardware.camera.scene.session import build
from scan_ros.tracking.calibration import CameraModel, PlaneCalibration
from scan_ros.tracking.marker import bead_seen_part, camera_pose_for_dot, dot_in_plane
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig


def test_bead_on_the_end_shows_its_far_side_only():
    # 3 mm ball 1 mm past the end of a 3.2 mm tube: the tube hides the disc's segment
    # beyond a chord 1 mm from the centre (area r^2 acos(d/r) - d sqrt(r^2 - d^2))
    r, d = 1.5e-3, 1.0e-3
    theta = np.arccos(d / r)
    cut = r * r * theta - d * np.sqrt(r * r - d * d)
    cut_centroid = 4 * r * np.sin(theta) ** 3 / (3 * (2 * theta - np.sin(2 * theta)))
    expected = cut * cut_centroid / (np.pi * r * r - cut)
    shift, share = bead_seen_part(r, 1.6e-3, d)
    assert shift == pytest.approx(expected, abs=3e-6)        # 0.148 mm past the centre
    assert share == pytest.approx(1 - cut / (np.pi * r * r), abs=0.01)
    # a ball clear of the end is seen whole; one wider than the tube stands out in front
    # of it, all but its rim's far side behind the end
    assert bead_seen_part(r, 1.6e-3, 1.6e-3) == pytest.approx((0.0, 1.0), abs=1e-6)
    assert bead_seen_part(2.5e-3, 1.6e-3, 0.0)[1] > 0.9


def test_dot_moved_back_onto_the_axis():
    rng = np.random.default_rng(3)
    cam = CameraModel.looking_at_plane(1280, 720, 0.09, 0.22, (0.004, 0.02),
                                       tilt_rad=(0.04, -0.03))
    pose_true = np.linalg.inv(np.vstack([np.column_stack([cam.rotation, cam.tvec]),
                                         [0, 0, 0, 1]]))
    c, forward = pose_true[:3, 3], pose_true[:3, 2]
    radius = 1.6e-3
    for _ in range(5):
        axis = rng.uniform([-0.03, 0.0], [0.03, 0.045])
        a = rng.uniform(0, 2 * np.pi)
        t = np.array([np.cos(a), np.sin(a)])
        t3 = np.array([t[0], 0.0, t[1]])
        n = -forward - (-forward @ t3) * t3
        n /= np.linalg.norm(n)
        dot = np.array([axis[0], 0.0, axis[1]]) + radius * n
        seen = c + (dot - c) * c[1] / (c[1] - dot[1])        # the ray's foot on y = 0
        assert np.linalg.norm(seen[[0, 2]] - axis) > 1e-5    # the parallax is real
        back = dot_in_plane(seen[[0, 2]], t, c, forward, radius)
        assert np.linalg.norm(back - axis) < 1e-9


def test_camera_placed_from_a_measured_distance_without_intrinsics():
    cam = CameraModel.looking_at_plane(1280, 720, 0.09, 0.25, (0.0, 0.02),
                                       tilt_rad=(0.03, 0.02))
    exact = PlaneCalibration.from_camera_model(cam)
    bare = PlaneCalibration(exact.width, exact.height, exact.homography)  # one view
    truth = camera_pose_for_dot(exact)
    assert camera_pose_for_dot(bare) is None                  # distance not measured
    pose = camera_pose_for_dot(bare, 0.25 * 1.05)             # a ruler 5 % off
    assert abs(pose[1, 3] - truth[1, 3]) == pytest.approx(0.0125, abs=1e-3)
    # the foot of the camera on the plane (where the parallax is zero) within 1 mm
    foot = pose[[0, 2], 3]
    assert np.linalg.norm(foot - truth[[0, 2], 3]) < 1e-3


@functools.lru_cache(maxsize=4)
def _frames(name: str, count: int) -> tuple:
    spec = next(s for s in splits.setups('tune') if s.name == name)
    with tempfile.TemporaryDirectory(prefix='scan_marker_') as tmp:
        cases = tuple(dataset.setup_cases('tune', spec, Path(tmp), 8, count, True))
    return cases, float(abs(build(spec, render=False).camera.centre_m[1]))


def _errors(name: str, count: int, **settings) -> list[tuple[float, float]]:
    """Tip error along the true tip tangent and in all [m] of each frame tracked."""
    cases, distance = _frames(name, count)
    out = []
    for case in cases:
        cfg = TrackerConfig(foreground=case.tracker['foreground'], **{
            k: case.tracker[k] for k in ('marker_color', 'marker_diameter_m',
                                         'marker_offset_m')},
            **{k: (round(distance, 2) if v == 'distance' else v) for k, v in settings.items()})
        res = BackboneTracker(case.calibration, cfg).measure(case.image)
        if res.ok:
            err = res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m'])
            out.append((float(err @ np.asarray(case.truth['tip_tangent'])),
                        float(np.linalg.norm(err))))
    return out


def test_bead_tip_not_pushed_past_the_end():
    """A red 3 mm bead 1 mm past the end (lit from above): taken as a disc seen whole, its
    seen centre puts the tip 0.1 - 0.3 mm beyond the truth; as a ball, within 0.06 mm on
    average (what is left is the lit side's lean on the seen outline)."""
    flat = [a for a, _ in _errors('t08_black_table_bead', 3, marker_shape='flat')]
    bead = [a for a, _ in _errors('t08_black_table_bead', 3, marker_shape='bead')]
    assert len(flat) == len(bead) == 3
    assert np.mean(flat) > 1e-4
    assert abs(np.mean(bead)) < 0.06e-3
    assert np.mean(flat) - np.mean(bead) == pytest.approx(0.148e-3, abs=0.01e-3)


def test_dot_parallax_from_the_measured_camera_distance():
    """A 2 mm dot painted 1 mm behind the tip, one-view calibration (no intrinsics): seen
    on the tube's surface it puts the tip 0.16 - 0.22 mm off (away from the camera's foot);
    with the camera's distance from the plane (to the centimetre) within 0.06 mm."""
    cases, _ = _frames('t05_amber_foam_dot', 3)
    assert all(c.calibration.camera_matrix is None for c in cases)
    flat = [e for _, e in _errors('t05_amber_foam_dot', 3, marker_shape='flat')]
    dot = [e for _, e in _errors('t05_amber_foam_dot', 3, marker_shape='dot',
                                 marker_camera_distance_m='distance')]
    unmeasured = [e for _, e in _errors('t05_amber_foam_dot', 3, marker_shape='dot')]
    assert len(flat) == len(dot) >= 2
    assert min(flat) > 0.15e-3
    assert max(dot) < 0.06e-3
    assert min(unmeasured) > 0.15e-3                      # nothing to place it with


def test_marker_centre_does_not_lean_toward_the_light():
    """A red disc lit from one side (its colour fading to a third across it) on grey: a
    centre weighed by brightness leans toward the lit side; the seen outline's does not."""
    from scan_ros.tracking.marker import MarkerFinder
    h, w, r = 120, 160, 14.0
    centre = np.array([80.3, 60.6])
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    # 4x supersampled coverage of the disc
    sub = (np.arange(4) + 0.5) / 4 - 0.5
    cover = np.zeros((h, w))
    for dy in sub:
        for dx in sub:
            cover += ((xs + dx - centre[0]) ** 2 + (ys + dy - centre[1]) ** 2 <= r * r) / 16
    light = np.clip(1.0 - (xs - centre[0] + r) / (3 * r), 0.33, 1.0)     # lit from the left
    red = np.stack([40 * light, 40 * light, 230 * light], axis=2)       # BGR
    grey = np.full((h, w, 3), 120.0)
    image = np.clip(np.round(grey * (1 - cover[..., None]) + red * cover[..., None]), 0,
                    255).astype(np.uint8)
    hit, why = MarkerFinder('red', 2 * r, min_value=30).find(image)
    assert hit is not None, why
    assert np.linalg.norm(hit.centre_px - centre) < 0.15    # weighed by chroma: 1.75 px


def test_bead_tip_follows_a_curve_fitted_through_the_bead(monkeypatch):
    """t08 frame 8 (a red bead, bend +59 deg, a ruler and a cable in view): the walk's last
    points before the bead run off the axis and the curve's direction at the bead, which
    carries the bead's 1 mm offset into the tip, is off; fitted again through the bead's
    centre the tip is within 0.2 mm (0.31 mm off without)."""
    from scan_ros.hardware.camera.scene.calibrate import calibrate
    spec = next(s for s in splits.setups('tune') if s.name == 't08_black_table_bead')
    session = build(spec, 8)
    with tempfile.TemporaryDirectory(prefix='scan_marker_') as tmp:
        cal = calibrate(session, Path(tmp)).checkerboard
    frame = session.frame(8)
    m = session.marker
    cfg = TrackerConfig(foreground=dataset.foreground(frame.image, frame.truth, session),
                        marker_color=m.colour, marker_diameter_m=m.diameter_m,
                        marker_offset_m=m.offset_m, marker_shape='bead')
    truth = np.asarray(frame.truth['tip_m'])

    def error() -> float:
        res = BackboneTracker(cal, cfg).measure(frame.image)
        assert res.ok, res.reason
        return float(np.linalg.norm(res.tip_m[[0, 2]] - truth))

    fitted = error()
    monkeypatch.setattr(BackboneTracker, '_through_marker', lambda *a: None)
    assert error() > 0.25e-3
    assert fitted < 0.2e-3


def test_marker_found_at_half_the_contrast(monkeypatch):
    """Veiling light (half the contrast, a grey lifted over the whole frame) halves a
    marker's saturation; measured above the image's black level it is found as before."""
    import cv2

    from scan_ros.tracking.marker import MarkerFinder
    x = np.arange(256) / 255.0
    lut = np.clip(np.round(255 * (0.5 * (x - 0.5) + 0.56)), 0, 255).astype(np.uint8)
    cases, _ = _frames('t08_black_table_bead', 3)

    def tracked() -> int:
        count = 0
        for case in cases:
            cfg = TrackerConfig(foreground=case.tracker['foreground'], marker_shape='bead', **{
                k: case.tracker[k] for k in ('marker_color', 'marker_diameter_m',
                                             'marker_offset_m')})
            res = BackboneTracker(case.calibration, cfg).measure(cv2.LUT(case.image, lut))
            if res.ok:
                err = np.linalg.norm(res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m']))
                assert err < 0.3e-3
                count += 1
        return count

    assert tracked() == 3
    monkeypatch.setattr(MarkerFinder, 'veil', lambda self, small: None)
    assert tracked() <= 1                         # the saturation test alone: 2 of 3 lost


def test_marker_merged_with_a_mat_line_is_not_taken(monkeypatch):
    """t12 frame 2 (a green dot on a black tube) over a green cutting mat whose grid line
    runs past the dot (bench/tracking_stress.py mat_under): the blob the search finds
    holds the mat beside the dot. Taken, the tip is 2 mm off (as main publishes it); not
    round, it is not."""
    import importlib.util

    from scan_ros.tracking.marker import MarkerFinder
    spec = importlib.util.spec_from_file_location(
        'tracking_stress', Path(__file__).resolve().parent.parent / 'bench' /
        'tracking_stress.py')
    stress = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stress)
    cases, distance = _frames('t12_black_cloth_dot', 3)
    case = cases[2]
    image, cal = stress.stressed(case, 'mat_under', case.calibration)
    cfg = TrackerConfig(foreground=case.tracker['foreground'], marker_shape='dot',
                        marker_camera_distance_m=round(distance, 2), **{
                            k: case.tracker[k] for k in ('marker_color', 'marker_diameter_m',
                                                         'marker_offset_m')})
    res = BackboneTracker(cal, cfg).measure(image)
    if res.ok:
        assert np.linalg.norm(res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m'])) < 1e-3
    monkeypatch.setattr(MarkerFinder, 'MAX_OUTSIDE', 1.0)
    res = BackboneTracker(cal, cfg).measure(image)
    assert res.ok and np.linalg.norm(res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m'])) > 1e-3

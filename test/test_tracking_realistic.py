"""The realistic renderer and validation set (scan_ros.hardware.camera.scene) themselves:
ground truth consistent with what is drawn, calibration through camera_calibrate, splits.

These check the renderer, not the tracker; the tracker's figures on the set are in
bench/bench_tracking_realistic.py.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from scan_ros.hardware.camera.scene import dataset, session, splits
from scan_ros.hardware.camera.scene.backbone import backbone_from_shape
from scan_ros.hardware.camera.scene.background import BackgroundSpec
from scan_ros.hardware.camera.scene.calibrate import calibrate, clicks
from scan_ros.hardware.camera.scene.camera import PinholeCamera
from scan_ros.hardware.camera.scene.compose import Stage, sample_offsets
from scan_ros.hardware.camera.scene.objects import Manipulator, Marker
from scan_ros.hardware.camera.scene.shading import TUBES, Lighting
from scan_ros.model import ScanModel, load_parameters

PARAMS = load_parameters()
RADIUS = PARAMS.tubes[0].outer_radius_m


def _camera(tilt=(3.0, -2.0), dist=(-0.12, 0.04, 2e-4, -3e-4, 0.0), width=1280, height=720):
    return PinholeCamera.aimed(width, height, np.array([0.002, 0.0, 0.0175]), 0.24, 0.095,
                               tilt_deg=tilt, roll_deg=1.5, dist=dist,
                               principal_offset_px=(7.0, -5.0))


def _coverage(cam, man, samples=21):
    """Fraction of each pixel the tube covers (from its sub-pixel samples)."""
    cov = np.zeros(cam.width * cam.height)
    for layer in man.render(cam, sample_offsets(samples), Lighting((), 0.2)):
        cov[layer.pix] = np.isfinite(layer.t).mean(axis=1)
    return cov.reshape(cam.height, cam.width)


def _bilinear(img, pts):
    x, y = pts[:, 0], pts[:, 1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
            + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy)


def test_projection_matches_opencv_and_inverts():
    cam = _camera()
    rng = np.random.default_rng(3)
    pts = rng.uniform([-0.03, -0.004, -0.005], [0.03, 0.004, 0.045], (200, 3))
    rvec = cv2.Rodrigues(cam.rotation)[0]
    tvec = -cam.rotation @ cam.centre_m
    ref, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, cam.matrix, cam.dist)
    px = cam.project(pts)
    assert np.abs(px - ref.reshape(-1, 2)).max() < 1e-6
    # a ray through a pixel of the image passes through the point that projects there
    inside = (px[:, 0] > -0.5) & (px[:, 0] < cam.width - 0.5) & (px[:, 1] > -0.5) & \
        (px[:, 1] < cam.height - 0.5)
    assert inside.sum() > 80
    px, pts = px[inside], pts[inside]
    dirs = cam.rays_at(px[:, 0], px[:, 1])
    to_pts = pts - cam.centre_m
    along = np.sum(to_pts * dirs, axis=1)
    miss = np.linalg.norm(to_pts - along[:, None] * dirs, axis=1)
    assert miss.max() < 2e-8          # 0.02 um at 0.25 m: far below a pixel


@pytest.mark.parametrize('tension_a, tension_b, force', [(4.0, 0.0, (0.0, 0.0, 0.0)),
                                                         (0.5, 8.6, (0.08, 0.0, -0.05))])
def test_silhouette_is_centred_on_the_truth_backbone(tension_a, tension_b, force):
    """On a plain scene the drawn tube's cross-sections are centred on the projected true
    backbone to a small fraction of a pixel and as wide as the tube (sleeved tube, tilted
    camera with lens distortion)."""
    cam = _camera()
    shape = ScanModel(PARAMS).solve(tension_a_n=tension_a, tension_b_n=tension_b,
                                    tip_force_n=force)
    bb = backbone_from_shape(shape, PARAMS)
    man = Manipulator(bb, PARAMS, TUBES['white'], 'sleeve', view_dir=cam.forward)
    cov = _coverage(cam, man)
    offsets, widths = [], []
    for s in np.arange(0.002, bb.length - 0.003, 0.001):
        p = bb.line.at([s])[0]
        t = bb.line.tangent_at(s)
        n = np.array([t[1], -t[0]])
        p3 = np.array([[p[0], 0.0, p[1]], [p[0] + 1e-5 * n[0], 0.0, p[1] + 1e-5 * n[1]]])
        c, c2 = cam.project(p3)
        e = (c2 - c) / np.linalg.norm(c2 - c)       # the normal's direction in the image
        half = RADIUS * cam.px_per_m_at(p3[0]) + 4.0
        u = np.arange(-half, half, 0.05)
        prof = _bilinear(cov, c + np.outer(u, e))
        offsets.append(np.sum(prof * u) / np.sum(prof))
        widths.append(np.sum(prof) * 0.05 / (2 * RADIUS * cam.px_per_m_at(p3[0])))
    assert np.max(np.abs(offsets)) < 0.1            # px
    assert np.abs(np.array(widths) - 1.0).max() < 0.01


def test_tube_ends_where_its_end_face_is_seen():
    """Along the projected axis the silhouette ends where the rim of the true end face
    crosses it (the end face seen edge-on or obliquely), within 0.15 px."""
    cam = _camera(tilt=(4.0, 3.0))
    for tension in (1.0, 5.5):
        bb = backbone_from_shape(ScanModel(PARAMS).solve(tension_a_n=tension), PARAMS)
        man = Manipulator(bb, PARAMS, TUBES['amber'], 'sleeve', view_dir=cam.forward)
        cov = _coverage(cam, man)
        tip = np.array([bb.tip[0], 0.0, bb.tip[1]])
        a = np.array([bb.tip_tangent[0], 0.0, bb.tip_tangent[1]])
        n = np.cross(a, [0.0, 1.0, 0.0])
        p_tip, p_ahead = cam.project(np.array([tip, tip + 1e-5 * a]))
        e = (p_ahead - p_tip) / np.linalg.norm(p_ahead - p_tip)
        e_perp = np.array([-e[1], e[0]])
        phi = np.linspace(0, 2 * np.pi, 20001)
        rim = tip + RADIUS * (np.outer(np.cos(phi), n) + np.outer(np.sin(phi), [0.0, 1.0, 0.0]))
        q = cam.project(rim) - p_tip
        along, perp = q @ e, q @ e_perp
        crossing = np.flatnonzero(np.sign(perp[:-1]) != np.sign(perp[1:]))
        expected = max(along[crossing])
        u = np.arange(-15.0, 15.0, 0.02)
        prof = _bilinear(cov, p_tip + np.outer(u, e))
        end = u[np.flatnonzero(prof >= 0.5)[-1]]
        assert abs(end - expected) < 0.15


def test_truth_is_the_model_shape():
    spec = splits.TUNE[4]      # amber, red dot
    sess = session.build(spec, render=False)
    for i, pose in enumerate(sess.poses):
        truth = sess.truth(i)
        assert np.allclose(truth['tip_m'], pose.shape.tip_position_m[[0, 2]], atol=1e-12)
        bb = np.asarray(truth['backbone_m'])
        assert np.allclose(bb[0], [0.0, 0.005], atol=1e-9)
        assert np.allclose(bb[-1], truth['tip_m'], atol=1e-9)
        length = np.sum(np.linalg.norm(np.diff(bb, axis=0), axis=1))
        assert abs(length - PARAMS.flexible_length_m) < 5e-5
        tip3 = np.array([[truth['tip_m'][0], 0.0, truth['tip_m'][1]]])
        assert np.allclose(truth['tip_px'], sess.camera.project(tip3)[0])
        marker = truth['marker']
        assert marker['kind'] == 'dot' and marker['offset_m'] == pytest.approx(-0.001)
        # the dot's centre is on the backbone 1 mm (of arc) behind the tip
        seg = np.linalg.norm(np.diff(bb, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        expected = np.array([np.interp(s[-1] - 0.001, s, bb[:, 0]),
                             np.interp(s[-1] - 0.001, s, bb[:, 1])])
        assert np.linalg.norm(np.asarray(marker['centre_m']) - expected) < 5e-6


def test_checkerboard_calibration_recovers_the_plane(tmp_path):
    """camera_calibrate on the rendered boards maps pixels to the true bending-plane point
    within 0.05 mm over the workspace (a tilted camera, and one with a strong lens)."""
    for spec in (splits.TUNE[12], splits.HELD_OUT[1]):      # mild lens; strong lens
        sess = session.build(spec)
        cal = calibrate(sess, tmp_path / spec.name)
        assert cal.checkerboard.method == 'checkerboard'
        assert cal.checkerboard.camera_matrix is not None          # lens calibrated too
        xs, zs = np.meshgrid(np.linspace(-0.02, 0.02, 9), np.linspace(0.0, 0.042, 9))
        pts = np.column_stack([xs.ravel(), np.zeros(xs.size), zs.ravel()])
        px = sess.camera.project(pts)
        inside = (px[:, 0] > 5) & (px[:, 0] < sess.camera.width - 5) & (px[:, 1] > 5) & \
            (px[:, 1] < sess.camera.height - 5)
        assert inside.sum() > 20
        back = cal.checkerboard.pixels_to_plane(px[inside])
        err = np.linalg.norm(back - pts[inside][:, [0, 2]], axis=1)
        assert err.max() < 5e-5, f'{spec.name}: {1000 * err.max():.3f} mm'
        # the two-point file comes from the same clicks through camera_calibrate too
        assert cal.two_point.method == 'two_point'
        origin, axis, side = clicks(sess.camera)
        assert np.allclose(cal.two_point.pixels_to_plane(np.array([origin]))[0], [0.0, 0.005])


def test_rendering_is_deterministic():
    spec = splits.HELD_OUT[0]     # cable over the tube, blur, noise
    first = session.build(spec).frame(1)
    again = session.build(spec).frame(1)
    assert first.jpeg == again.jpeg
    assert json.dumps(first.truth) == json.dumps(again.truth)


def test_frames_look_like_camera_frames():
    """Noise, JPEG and the shadow are there: the background is not flat, the frame is the
    decoded JPEG, the tube's shadow darkens the background next to it."""
    spec = splits.TUNE[0]
    sess = session.build(spec)
    pose = sess.poses[0]
    frame = sess.frame(0)
    assert frame.image.shape == (720, 1280, 3) and frame.image.dtype == np.uint8
    decoded = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(decoded, frame.image)
    stage = sess.ensure_stage()
    plain = stage.static_bg
    lit = stage.radiance([[sess.manipulator(pose.backbone)]])
    darker = (lit.sum(axis=2) < 0.7 * plain.sum(axis=2))
    assert darker.sum() > 500               # a cast shadow (and the tube itself)
    grey = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY).astype(float)
    patch = grey[20:60, 20:60]
    assert patch.std() > 0.5                # sensor noise / texture


def test_held_out_conditions_are_not_in_tune():
    tune, held = splits.TUNE, splits.HELD_OUT
    for axis in ('background', 'light', 'holder'):
        assert not {getattr(s, axis) for s in tune} & {getattr(s, axis) for s in held}, axis
    assert not {s.seed for s in tune} & {s.seed for s in held}
    tune_distractors = {d for s in tune for d in s.distractors}
    for spec in held:       # a held-out set-up with clutter has a kind tune never shows
        assert not spec.distractors or set(spec.distractors) - tune_distractors, spec.name
    assert {s.lens for s in held} - {'none'} and not ({s.lens for s in held} - {'none'}) & \
        {s.lens for s in tune}
    assert max(s.tilt_deg[1] for s in tune) <= min(s.tilt_deg[0] for s in held)
    tune_markers = {s.marker for s in tune} - {'none'}        # kind:colour:diameter:offset
    held_markers = {s.marker for s in held} - {'none'}
    assert held_markers and not tune_markers & held_markers


@pytest.mark.parametrize('split', splits.SPLITS)
def test_every_setup_of_a_split_renders(split):
    """Every set-up of the split draws its shapes, frames them in view and renders."""
    seen = 0
    for case in dataset.cases(split, frames_per_setup=1, samples=1, calibrated=False):
        w, h = (int(v) for v in case.conditions['resolution'].split('x'))
        assert case.image.shape == (h, w, 3)
        assert case.truth['border_mm'] > 0.0         # the whole tube is in the frame
        assert abs(case.truth['bending_deg']) <= session.MAX_BEND_DEG + 1.0
        assert case.tracker['foreground'] in ('dark', 'bright')
        assert case.label.startswith(case.name)
        seen += 1
    assert seen == len(splits.setups(split))


def test_write_and_load_a_set(tmp_path):
    counts = dataset.write(tmp_path, ('tune',), samples=2, frames_per_setup=2, only='t02')
    assert counts == {'tune': 2}
    loaded = list(dataset.load(tmp_path, 'tune'))
    assert [c.name for c in loaded] == ['tune/t02_white_cloth/00', 'tune/t02_white_cloth/01']
    assert loaded[0].calibration.method == 'checkerboard'
    assert (tmp_path / 'tune_contact_sheet.jpg').is_file()
    assert loaded[1].truth['tip_m'] == json.loads(
        (tmp_path / 'tune' / 't02_white_cloth' / '01.json').read_text())['truth']['tip_m']


def test_plain_stage_background_is_uniform():
    """The 'plain' background has no texture: its only variation is the light."""
    cam = _camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0), width=320, height=240)
    stage = Stage(cam, Lighting((), 0.3), BackgroundSpec('plain', 0.01), [])
    img = stage.static_bg
    assert np.ptp(img) < 1e-5


def test_marker_bead_hides_the_tube_end():
    cam = _camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    bb = backbone_from_shape(ScanModel(PARAMS).solve(tension_a_n=3.0), PARAMS)
    bead = Marker('bead', 'red', 0.003, 0.001)
    man = Manipulator(bb, PARAMS, TUBES['black'], 'sleeve', bead, view_dir=cam.forward)
    cov = _coverage(cam, man, 8)
    centre = cam.project(man.marker_centre3.reshape(1, 3))[0]
    r_px = 0.0015 * cam.px_per_m_at(man.marker_centre3)
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    disc = (u - centre[0]) ** 2 + (v - centre[1]) ** 2 < (0.9 * r_px) ** 2
    assert cov[disc].min() == 1.0
    assert np.allclose(man.marker_axis_point(), bb.tip + 0.001 * bb.tip_tangent)

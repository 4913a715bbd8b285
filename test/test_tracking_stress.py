"""The harder frames of bench_tracking_realistic.py --stress (bench/tracking_stress.py): every
stress gives a frame of its calibration's size, and where it moves the pixels (shift,
scale) the calibration moves with them, so the truth stays where it was in the plane."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from scan_ros.hardware.camera.scene import dataset
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig

# a file of bench/ (not a package): loaded by its path, as bench/bench.py loads the benches
_SPEC = importlib.util.spec_from_file_location(
    'tracking_stress', Path(__file__).resolve().parent.parent / 'bench' / 'tracking_stress.py')
tracking_stress = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(tracking_stress)


@pytest.fixture(scope='module')
def case(tmp_path_factory):
    return next(dataset.cases('tune', tmp_path_factory.mktemp('stress'), frames_per_setup=1,
                              only='t04'))


def test_every_stress_gives_a_frame_of_its_calibration(case):
    for name in tracking_stress.STRESSES:
        image, cal = tracking_stress.stressed(case, name, case.calibration)
        assert image.dtype == np.uint8 and image.shape[2] == 3, name
        assert image.shape[:2] == (cal.height, cal.width), name
        again, _ = tracking_stress.stressed(case, name, case.calibration)
        assert np.array_equal(image, again), f'{name} is not repeatable'


@pytest.mark.parametrize('name', ['shift', 'scale'])
def test_a_moved_image_keeps_its_truth_in_the_plane(case, name):
    image, cal = tracking_stress.stressed(case, name, case.calibration)
    tip = np.asarray(case.truth['tip_m'])
    old = case.calibration.plane_to_pixels(tip[None])[0]
    new = cal.plane_to_pixels(tip[None])[0]
    assert np.linalg.norm(new - old) > 0.1                  # the pixels did move
    assert np.allclose(cal.pixels_to_plane(new[None])[0], tip, atol=1e-9)
    res = BackboneTracker(cal, TrackerConfig(foreground=case.tracker['foreground'])
                          ).measure(image)
    assert res.ok, res.reason
    assert np.linalg.norm(res.tip_m[[0, 2]] - tip) < 0.3e-3

"""Cross profiles (scan_ros.tracking.profiles) against plain definitions: the strip's mean
colours, the box-difference step sizes and the tube found in a profile of known edges.

The profiler computes these through shortcuts chosen for speed (cv2.reduce's average, the
step filter run on the profile as one image row, cumulative sums by cv2.integral); these
tests hold them to what they stand for, in grey and colour.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from scan_ros.tracking.profiles import PAIR, CrossProfiler, TubeLook, read_strip


def _image(colour: bool, left_px: int = 44, right_px: int = 61, seed: int = 3) -> np.ndarray:
    """A dark vertical tube (columns left_px ... right_px - 1) on a light, noisy table."""
    rng = np.random.default_rng(seed)
    img = np.full((120, 120), 190.0)
    img[:, left_px:right_px] = 60.0
    img += rng.normal(0.0, 4.0, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    if not colour:
        return img
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    bgr[..., 2] = cv2.add(bgr[..., 2], 20)      # a tint: the channels differ
    return bgr


def _reference_steps(v: np.ndarray, h: int) -> np.ndarray:
    """Box-difference step sizes by their definition (float64): the mean of the h samples
    after each sample minus that of the h before it, RMS over the channels."""
    n = len(v)
    pad = np.concatenate([np.repeat(v[:1], h, axis=0), v, np.repeat(v[-1:], h, axis=0)])
    out = np.zeros(n)
    for k in range(n):
        after = pad[k + h + 1:k + 2 * h + 1].mean(axis=0)
        before = pad[k:k + h].mean(axis=0)
        out[k] = np.sqrt(np.mean((after - before) ** 2))
    return out


@pytest.mark.parametrize('colour', [False, True])
def test_sample_gives_the_lines_mean_colours(colour):
    prof = CrossProfiler(17.0, 20.0)
    img = _image(colour)
    v, k0, k1 = prof.sample(img, 60.0, 60.0, 0.0, 1.0)
    sums, s0, s1 = read_strip(img, 60.0, 60.0, 0.0, 1.0, prof.n, prof.LINES, prof.half,
                              prof.along_half, prof.ds, 2.0 * prof.along_half /
                              (prof.LINES - 1))
    assert v.shape == (prof.n, 3 if colour else 1) and v.dtype == np.float32
    assert (k0, k1) == (s0, s1) == (0, prof.n)
    np.testing.assert_array_equal(v, sums * np.float32(1.0 / prof.LINES))
    assert float(v.min()) < 80.0 < 170.0 < float(v.max())     # the tube and the table


@pytest.mark.parametrize('colour', [False, True])
@pytest.mark.parametrize('diameter', [9.0, 17.0, 40.0])
def test_steps_are_box_differences(colour, diameter):
    prof = CrossProfiler(diameter, 20.0)
    v, _, _ = prof.sample(_image(colour), 60.0, 60.0, 0.0, 1.0)
    size = prof.steps(v)
    ref = _reference_steps(v.astype(np.float64), prof.h)
    assert size.shape == (prof.n,)
    np.testing.assert_allclose(size[prof.h - 1:prof.n - prof.h], ref[prof.h - 1:prof.n - prof.h],
                               atol=1e-3)
    assert float(size.max()) > 100.0                  # the tube's edges are steps of ~130


@pytest.mark.parametrize('colour', [False, True])
def test_find_places_the_tube_between_its_edges(colour):
    prof = CrossProfiler(17.0, 20.0)
    img = _image(colour)
    # the profile runs across the image from x = 60 - half to 60 + half; its normal is -x
    v, k0, k1 = prof.sample(img, 60.0, 60.0, 0.0, 1.0)
    hit = prof.find(v, k0, k1, 17.0, 10.0)
    assert hit is not None and hit.kind == PAIR
    # the tube spans x = 43.5 ... 60.5 (pixel centres 44 ... 60): centre 52, 8 px from 60
    assert hit.offset_px == pytest.approx(8.0, abs=0.3)
    assert hit.width_px == pytest.approx(17.0, abs=0.5)
    channels = 3 if colour else 1
    assert len(hit.inside) == len(hit.left) == len(hit.right) == channels
    assert hit.inside[0] == pytest.approx(60.0, abs=3.0)
    assert hit.left[0] == pytest.approx(190.0, abs=3.0)
    assert hit.right[0] == pytest.approx(190.0, abs=3.0)
    if colour:
        assert hit.inside[2] - hit.inside[0] == pytest.approx(20.0, abs=2.0)
    # the same profile with the tube's look known: the same pair
    look = TubeLook(list(hit.inside), list(hit.left), list(hit.right))
    again = prof.find(v, k0, k1, 17.0, 10.0, look)
    assert again is not None and again.offset_px == hit.offset_px


def test_find_without_a_tube_finds_nothing():
    prof = CrossProfiler(17.0, 20.0)
    img = _image(True, left_px=0, right_px=0)           # an empty table
    v, k0, k1 = prof.sample(img, 60.0, 60.0, 0.0, 1.0)
    assert prof.find(v, k0, k1, 17.0, 10.0) is None


def test_profile_cut_by_the_border_reads_only_inside():
    prof = CrossProfiler(17.0, 20.0)
    img = _image(True, left_px=4, right_px=21)
    # centred 10 px from the left border: the profile's far end (normal -x) is outside
    v, k0, k1 = prof.sample(img, 20.0, 60.0, 0.0, 1.0)
    assert k0 == 0 and k1 < prof.n
    hit = prof.find(v, k0, k1, 17.0, 10.0)
    assert hit is not None and hit.kind == PAIR
    assert hit.offset_px == pytest.approx(8.0, abs=0.3)

"""The tip_targets report's sinusoid breakdown: the true angle's lag, the error without it,
and the share near straight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scan_ros.control.shape_map import LOADING, ShapeMap
from scan_ros.experiments import tip_report
from scan_ros.experiments.tip_report import lag_s
from scan_ros.model import ScanModel, load_parameters


def test_lag_s_finds_the_delay_of_a_late_follower():
    t = np.arange(0.0, 20.0, 0.04)
    ref = 1.5 * np.sin(2 * math.pi * 0.05 * t)
    late = 1.5 * np.sin(2 * math.pi * 0.05 * (t - 0.12))
    assert lag_s(t, ref, late) == pytest.approx(0.12, abs=0.006)
    assert lag_s(t, ref, ref) == 0.0


@pytest.fixture(scope='module')
def truth() -> ShapeMap:
    return ShapeMap(ScanModel(load_parameters()), 9.0, 0.0, 0.1)


def _row(truth: ShapeMap, delay_s: float, offset_rad: float) -> dict:
    """A sinusoid step whose true manipulator follows the goal ``delay_s`` late and
    ``offset_rad`` short (on the pulled branch of each side)."""
    t = np.arange(0.0, 20.0, 0.05)
    ref = -1.2 * np.cos(2 * math.pi * 0.05 * t)
    angle = -1.2 * np.cos(2 * math.pi * 0.05 * (t - delay_s))
    angle = angle - np.sign(angle) * offset_rad
    tips = [truth.tip_for_angle(a, LOADING).tolist() for a in angle]
    return {'kind': 'sinusoid', 'label': 'sine', 'duration_s': 20.0, 'amplitude_rad': 1.2,
            'frequency_hz': 0.05,
            'series': {'true_t_s': t.tolist(), 'true_tip_m': tips,
                       'true_angle_rad': angle.tolist(), 'reference_rad': ref.tolist()}}


def test_the_sinusoid_breakdown_separates_lag_from_shape_error(truth):
    lagging = tip_report._sinusoid([_row(truth, 0.15, 0.0)], truth)
    assert lagging['lag_s'] == pytest.approx(0.15, abs=0.011)
    assert lagging['tracking_rms_mm'] > 0.5
    assert lagging['tracking_rms_lag_removed_mm'] < 0.2 * lagging['tracking_rms_mm']
    short = tip_report._sinusoid([_row(truth, 0.0, 0.02)], truth)
    assert short['lag_s'] < 0.011
    assert short['tracking_rms_lag_removed_mm'] == pytest.approx(short['tracking_rms_mm'],
                                                                 rel=0.1)
    # the same offset everywhere: the share near straight is about the share of the time
    near = np.mean(np.abs(-1.2 * np.cos(2 * math.pi * 0.05 * np.arange(0.0, 20.0, 0.05)))
                   < tip_report.CROSSING_RAD)
    assert 0.5 * near < short['crossing_error_share'] < 2.0 * near

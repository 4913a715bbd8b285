"""The tracker's short-array median and percentile give numpy's values exactly."""

import math

import numpy as np
import pytest

from scan_ros.tracking.stats import median, percentile


def test_median_and_percentile_match_numpy():
    rng = np.random.default_rng(7)
    for i in range(500):
        x = rng.normal(size=int(rng.integers(1, 60))) * 10.0 ** rng.uniform(-3, 3)
        if i % 5 == 0:
            x = np.round(x)             # ties
        assert median(x) == float(np.median(x))
        for q in (0.0, 20.0, 50.0, 60.0, 100.0, 37.5):
            assert percentile(x, q) == float(np.percentile(x, q))


def test_nan_gives_nan_and_empty_is_an_error():
    assert math.isnan(median([1.0, np.nan, 2.0]))
    assert math.isnan(percentile([np.nan, 1.0], 20.0))
    with pytest.raises(ValueError, match='empty'):
        median([])
    with pytest.raises(ValueError, match='empty'):
        percentile(np.zeros(0), 50.0)

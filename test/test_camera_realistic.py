"""The tracker on the realistic validation set (scan_ros.hardware.camera.scene).

A few set-ups of each split, rendered and calibrated with camera_calibrate as on the bench
(bench/bench_tracking_realistic.py measures the whole set). What must hold everywhere:
a tip published as tracked is never more than 1 mm off, and a frame the tracker is
unsure of is reported lost with its reason and without a tip. On the ``tune`` set-ups the
tracker was tuned on, the fraction tracked and the accuracy must also not fall below
what it reached (these bars are today's figures, below the issue's targets of 95 % and
0.1 mm: a regression check, not the goal). The ``held_out`` set-ups were never tuned on:
only the safety property is asserted there.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import pytest

from scan_ros.hardware.camera.scene import dataset, splits
from scan_ros.hardware.camera.scene.session import build
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig

WRONG_M = 1e-3
TUNE_SETUPS = ('t01_amber_table', 't04_black_wood', 't08_black_table_bead',
               't09_amber_cloth_edge', 't12_black_cloth_dot')
HELD_OUT_SETUPS = ('h03_amber_paper', 'h05_blue_paper_dot', 'h07_oxide_mat_bead',
                   'h11_white_mat_dot')


@functools.lru_cache(maxsize=2)
def _cases(split: str, names: tuple[str, ...], frames: int) -> tuple:
    specs = {s.name: s for s in splits.setups(split)}
    out = []
    with tempfile.TemporaryDirectory(prefix='scan_realistic_') as tmp:
        for name in names:
            out += list(dataset.setup_cases(split, specs[name], Path(tmp) / name, 8, frames,
                                            True))
    return tuple(out)


@functools.lru_cache(maxsize=16)
def _camera_distance_m(split: str, setup: str) -> float:
    """The camera's distance from the plane to the centimetre (a bench user's ruler)."""
    spec = next(s for s in splits.setups(split) if s.name == setup)
    return round(float(abs(build(spec, render=False).camera.centre_m[1])), 2)


def _settings(case: dataset.Case, mode: str) -> TrackerConfig:
    """What a bench user sets for the set-up (as bench_tracking_realistic.py does)."""
    kw = {'foreground': case.tracker['foreground']}
    if mode == 'marker':
        kw.update({k: case.tracker[k] for k in
                   ('marker_color', 'marker_diameter_m', 'marker_offset_m')})
        kw['marker_shape'] = case.marker_kind
        if case.marker_kind == 'dot':
            kw['marker_camera_distance_m'] = _camera_distance_m(case.split, case.setup)
    return TrackerConfig(**kw)


def _in_mode(case: dataset.Case, mode: str) -> bool:
    kind = case.marker_kind
    return kind in ('none', 'dot') if mode == 'markerless' else kind in ('dot', 'bead')


def _run(cases, mode: str) -> tuple[list[float], list[str]]:
    errors, lost = [], []
    for case in cases:
        if not _in_mode(case, mode):
            continue
        res = BackboneTracker(case.calibration, _settings(case, mode)).measure(case.image)
        if res.ok:
            err = float(np.linalg.norm(res.tip_m[[0, 2]] - np.asarray(case.truth['tip_m'])))
            assert np.isfinite(err) and err <= WRONG_M, \
                f'{case.name} ({mode}): a tip {1000 * err:.2f} mm off published as tracked'
            errors.append(err)
        else:
            assert res.tip_m is None and res.backbone_m is None
            assert res.reason, f'{case.name} ({mode}): lost without a reason'
            lost.append(f'{case.name}: {res.reason}')
    return errors, lost


@pytest.mark.parametrize('mode, least_tracked, mean_mm, max_mm', [
    ('markerless', 9, 0.15, 0.45),      # today 10 of 12, mean 0.083 mm, max 0.335 mm
    ('marker', 4, 0.2, 0.3),            # today 5 of 6, mean 0.122 mm, max 0.209 mm
])
def test_tune_setups_tracked_accurately_and_never_wrong(mode, least_tracked, mean_mm, max_mm):
    errors, lost = _run(_cases('tune', TUNE_SETUPS, 3), mode)
    print(f'\n{mode}: {len(errors)} tracked, {len(lost)} lost; tip error mean '
          f'{1000 * np.mean(errors):.3f} max {1000 * np.max(errors):.3f} mm')
    for line in lost:
        print('  lost', line)
    assert len(errors) >= least_tracked
    assert 1000 * np.mean(errors) <= mean_mm and 1000 * np.max(errors) <= max_mm


@pytest.mark.parametrize('mode', ['markerless', 'marker'])
def test_held_out_setups_never_publish_a_wrong_tip(mode):
    errors, lost = _run(_cases('held_out', HELD_OUT_SETUPS, 2), mode)
    print(f'\nheld out, {mode}: {len(errors)} tracked, {len(lost)} lost')

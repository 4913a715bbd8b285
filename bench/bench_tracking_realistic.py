"""Camera tracking on the realistic validation set, per split (tune / held_out) and mode.

    python bench/bench_tracking_realistic.py                 # both splits, both modes
    python bench/bench_tracking_realistic.py --split held_out --by material
    python bench/bench_tracking_realistic.py --set foreground=dark --frames DIR -v
    python bench/bench_tracking_realistic.py --jitter-um 1.5,3,5   # base point a little off
    python bench/bench_tracking_realistic.py --split tune --stress all --by stress

The set is rendered by ``scan_ros.hardware.camera.scene`` (independently of the tracker),
calibrated with ``camera_calibrate`` on rendered checkerboards, and kept in a folder
(``--frames``; default ``bench/.cache/realistic_frames``, rewritten when the split
definitions change). Each frame is measured on its own with ``BackboneTracker.measure``
(no temporal gate: for a still scene that is what camera_node would publish once the
track is confirmed), with the settings a bench user would give for the set-up (foreground
polarity, the marker's colour, diameter, offset and shape) and otherwise the defaults.

Modes: ``markerless`` (frames without a marker or with a painted dot; the tube end is
tracked), ``marker`` (frames with a dot or a bead; the marker is tracked). Per split and
mode: the fraction of frames tracked, the mean and max tip error over tracked frames, the
number of tracked tips more than 1 mm off or not finite (a wrong tip published as good),
and why the other frames were lost. ``calibration_floor`` is the error of the calibration
alone at the true tip pixel: no tracker can do better on average.

``--stress NAME,...`` (or ``all``) measures every frame once per stress instead, each a
harder version of it (light, blur, noise, a moved or scaled image, clutter near the tip:
see bench/tracking_stress.py); ``--by stress`` breaks the figures down by it.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import tracking_stress  # noqa: E402

from scan_ros.hardware.camera.scene import dataset  # noqa: E402
from scan_ros.hardware.camera.scene.session import build  # noqa: E402
from scan_ros.hardware.camera.scene.splits import SPLITS, setups  # noqa: E402
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig  # noqa: E402

DEFAULT_FOLDER = Path(__file__).resolve().parent / '.cache' / 'realistic_frames'
MODES = ('markerless', 'marker')
WRONG_M = 0.001


def frames(folder: Path, split: str) -> list[dataset.Case]:
    """The split's cases from ``folder``, written there first if missing or outdated."""
    try:
        return list(dataset.load(folder, split))
    except (FileNotFoundError, ValueError):
        start = time.perf_counter()
        dataset.write(folder, (split,))
        print(f'# rendered {split} into {folder} in {time.perf_counter() - start:.0f} s',
              file=sys.stderr)
        return list(dataset.load(folder, split))


def in_mode(case: dataset.Case, mode: str) -> bool:
    kind = case.marker_kind
    return kind in ('none', 'dot') if mode == 'markerless' else kind in ('dot', 'bead')


def config_for(case: dataset.Case, mode: str, overrides: dict) -> TrackerConfig:
    settings = {'foreground': case.tracker['foreground']}
    if mode == 'marker':
        settings.update({k: case.tracker[k] for k in
                         ('marker_color', 'marker_diameter_m', 'marker_offset_m')})
        # what the user glued or painted on the tip: a ball on the axis or a painted dot,
        # and for a dot the camera's distance from the plane as a ruler gives it
        settings['marker_shape'] = case.marker_kind
        if case.marker_kind == 'dot':
            settings['marker_camera_distance_m'] = camera_distance_m(case)
    settings.update(overrides)
    return TrackerConfig(**settings)


@functools.cache
def _camera_distance(split: str, setup: str) -> float:
    spec = next(s for s in setups(split) if s.name == setup)
    return float(abs(build(spec, render=False).camera.centre_m[1]))


def camera_distance_m(case: dataset.Case) -> float:
    """The camera's distance from the bending plane, to the centimetre, as a bench user
    measures it with a ruler (the set-up's camera, drawn again from its seed)."""
    return round(_camera_distance(case.split, case.setup), 2)


def reason_key(text: str) -> str:
    return re.sub(r'-?\d+(\.\d+)?', '#', text or 'no reason given')


def measure_case(case: dataset.Case, mode: str, overrides: dict, calibration: str,
                 stress: str = '') -> dict:
    cal = case.calibration if calibration == 'checkerboard' else case.two_point
    truth = np.asarray(case.truth['tip_m'])
    floor = float(np.linalg.norm(cal.pixels_to_plane(np.asarray([case.truth['tip_px']]))[0]
                                 - truth))
    row = {'name': case.name + (f' {stress}' if stress else ''), 'label': case.label,
           'conditions': {**case.conditions, 'stress': stress or 'none'},
           'calibration_floor_m': floor}
    image = case.image
    if stress:
        image, cal = tracking_stress.stressed(case, stress, cal)
    try:
        tracker = BackboneTracker(cal, config_for(case, mode, overrides))
        start = time.perf_counter()
        with np.errstate(all='ignore'):
            res = tracker.measure(image)
        row['ms'] = 1000.0 * (time.perf_counter() - start)
    except Exception as exc:   # a crash on a frame is a finding, not the end of the run
        row.update(ok=False, reason=f'exception {type(exc).__name__}: {exc}')
        return row
    row.update(ok=bool(res.ok), reason=res.reason)
    if res.ok and res.tip_m is not None:
        tip = np.asarray(res.tip_m, float)[[0, 2]]
        row['tip_m'] = tip.tolist()
        row['error_m'] = float(np.linalg.norm(tip - truth))
        if res.backbone_m is not None:
            bb = np.asarray(res.backbone_m, float)[:, [0, 2]]
            ref = np.asarray(case.truth['backbone_m'])
            d = np.linalg.norm(bb[:, None, :] - ref[None, :, :], axis=2).min(axis=1)
            row['backbone_error_m'] = float(d.max())
    return row


def summarise(rows: list[dict]) -> dict:
    n = len(rows)
    tracked = [r for r in rows if r.get('ok')]
    all_errors = np.array([r.get('error_m', np.nan) for r in tracked])
    errors = all_errors[np.isfinite(all_errors)]
    floors = np.array([r['calibration_floor_m'] for r in rows]) if rows else np.zeros(0)
    lost = Counter(reason_key(r.get('reason', '')) for r in rows if not r.get('ok'))
    bb = [r['backbone_error_m'] for r in tracked if 'backbone_error_m' in r]
    return {
        'frames': n,
        'tracked': len(tracked),
        'tracked_fraction': len(tracked) / n if n else float('nan'),
        'tip_error_mean_mm': float(1000 * errors.mean()) if len(errors) else float('nan'),
        'tip_error_max_mm': float(1000 * errors.max()) if len(errors) else float('nan'),
        'wrong_tips': int(np.sum(~(all_errors <= WRONG_M))),     # NaN tips are wrong too
        'nan_tips': int(np.sum(~np.isfinite(all_errors))),
        'backbone_error_max_mm': float(1000 * max(bb)) if bb else float('nan'),
        'calibration_floor_mean_mm': float(1000 * floors.mean()) if len(floors) else
        float('nan'),
        'calibration_floor_max_mm': float(1000 * floors.max()) if len(floors) else float('nan'),
        'lost_reasons': dict(lost.most_common()),
    }


def jittered(overrides: dict, jitter_um: tuple[float, ...]) -> list[dict]:
    """The overrides once as given and once per base-point offset of ``jitter_um``
    (micrometres, each in a direction of its own): the base point a calibration puts a
    few micrometres off, where a check that only just holds shows up as a wrong tip."""
    base = TrackerConfig(**{k: v for k, v in overrides.items()
                            if k in ('base_x_m', 'base_z_m')})
    out = [dict(overrides)]
    for i, um in enumerate(jitter_um):
        angle = 2.0 * np.pi * (i + 0.5) / max(len(jitter_um), 1)
        out.append({**overrides, 'base_x_m': base.base_x_m + 1e-6 * um * np.cos(angle),
                    'base_z_m': base.base_z_m + 1e-6 * um * np.sin(angle)})
    return out


def evaluate(folder: Path, splits: tuple[str, ...], overrides: dict,
             calibration: str = 'checkerboard', jitter_um: tuple[float, ...] = (),
             stresses: tuple[str, ...] = ()) -> dict:
    """{split: {mode: (summary, rows)}}; with ``jitter_um`` every frame is measured once
    more per base-point offset (see :func:`jittered`), each a row of its own; with
    ``stresses`` once per stress (bench/tracking_stress.py) instead of as rendered."""
    out: dict = {}
    cv2.setNumThreads(1)
    for split in splits:
        cases = frames(folder, split)
        out[split] = {}
        for mode in MODES:
            rows = [measure_case(c, mode, o, calibration, st) for c in cases
                    if in_mode(c, mode) for o in jittered(overrides, jitter_um)
                    for st in (stresses or ('',))]
            out[split][mode] = (summarise(rows), rows)
    return out


def run() -> dict[str, float]:
    """Figures for bench/bench.py (the set is cached in DEFAULT_FOLDER)."""
    threads = cv2.getNumThreads()
    try:
        results = evaluate(DEFAULT_FOLDER, SPLITS, {})
    finally:
        cv2.setNumThreads(threads)
    figures: dict[str, float] = {}
    for split, modes in results.items():
        for mode, (summary, _) in modes.items():
            key = f'realistic_{split}_{mode}'
            figures[f'{key}_tracked_fraction'] = summary['tracked_fraction']
            figures[f'{key}_tip_error_mean_mm'] = summary['tip_error_mean_mm']
            figures[f'{key}_tip_error_max_mm'] = summary['tip_error_max_mm']
            figures[f'{key}_wrong_tips'] = float(summary['wrong_tips'])
            figures[f'{key}_frames'] = float(summary['frames'])
    return figures


def _parse_set(items: list[str]) -> dict:
    fields = TrackerConfig.__dataclass_fields__
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or name not in fields:
            raise SystemExit(f'--set {item!r}: expected name=value with a TrackerConfig field')
        default = fields[name].default
        try:
            out[name] = type(default)(value) if not isinstance(default, bool) else \
                value.lower() in ('1', 'true', 'yes')
        except ValueError:
            raise SystemExit(f'--set {item!r}: not a {type(default).__name__}') from None
    return out


def _print(results: dict, by: str | None, verbose: bool) -> None:
    for split, modes in results.items():
        for mode, (s, rows) in modes.items():
            print(f'{split:9s} {mode:10s} tracked {s["tracked"]:3d}/{s["frames"]:3d} '
                  f'({100 * s["tracked_fraction"]:5.1f} %)  tip error mean '
                  f'{s["tip_error_mean_mm"]:.3f} mm  max {s["tip_error_max_mm"]:.3f} mm  '
                  f'wrong (>1 mm or NaN) {s["wrong_tips"]}  calibration floor mean '
                  f'{s["calibration_floor_mean_mm"]:.3f} mm')
            for reason, count in s['lost_reasons'].items():
                print(f'{"":21s}lost {count:3d}  {reason}')
            if by:
                groups = defaultdict(list)
                for r in rows:
                    value = r['conditions'].get(by)
                    groups[str(value)].append(r)
                for value, group in sorted(groups.items()):
                    g = summarise(group)
                    print(f'{"":21s}{by}={value:22s} {g["tracked"]:3d}/{g["frames"]:3d}  mean '
                          f'{g["tip_error_mean_mm"]:.3f}  max {g["tip_error_max_mm"]:.3f} mm  '
                          f'wrong {g["wrong_tips"]}')
            if verbose:
                for r in rows:
                    err = f'{1000 * r["error_m"]:.3f} mm' if 'error_m' in r else r['reason']
                    print(f'{"":21s}{r["name"]:40s} {err}')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=Path, default=DEFAULT_FOLDER,
                        help='folder of the rendered set (written there if missing)')
    parser.add_argument('--split', choices=SPLITS + ('all',), default='all')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='override a TrackerConfig field for every frame')
    parser.add_argument('--calibration', choices=('checkerboard', 'two_point'),
                        default='checkerboard')
    parser.add_argument('--by', metavar='CONDITION',
                        help='break the figures down by a condition (material, background, '
                        'light, lens, resolution, marker, holder, ...)')
    parser.add_argument('--jitter-um', metavar='D,D,...', default='',
                        help='measure every frame again with the base point moved by each of '
                        'these distances [um] (robustness of the checks; e.g. 1.5,3,5)')
    parser.add_argument('--stress', metavar='NAME,...|all', default='',
                        help='measure every frame once per stress instead (harder versions '
                        'of it, see bench/tracking_stress.py: '
                        f'{", ".join(tracking_stress.STRESSES)})')
    parser.add_argument('--json', action='store_true', help='print the summaries as JSON')
    parser.add_argument('-v', '--verbose', action='store_true', help='one line per frame')
    args = parser.parse_args(argv)
    splits = SPLITS if args.split == 'all' else (args.split,)
    try:
        jitter = tuple(float(v) for v in args.jitter_um.split(',') if v.strip())
    except ValueError:
        raise SystemExit(f'--jitter-um {args.jitter_um!r}: expected numbers separated by '
                         'commas') from None
    names = tuple(tracking_stress.STRESSES) if args.stress == 'all' else tuple(
        v.strip() for v in args.stress.split(',') if v.strip())
    unknown = [n for n in names if n not in tracking_stress.STRESSES]
    if unknown:
        raise SystemExit(f'--stress {",".join(unknown)}: unknown; expected some of '
                         f'{", ".join(tracking_stress.STRESSES)} or all')
    results = evaluate(args.frames, splits, _parse_set(args.set), args.calibration, jitter,
                       names)
    if args.json:
        print(json.dumps({sp: {m: s for m, (s, _) in modes.items()}
                          for sp, modes in results.items()}, indent=1))
    else:
        _print(results, args.by, args.verbose)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""camera_track: track the manipulator in images or a video offline, one JSON line per frame.

    camera_track --calibration cal.yaml [--params-file config/real_rig.yaml]
                 [--set name=value ...] [--overlay DIR] INPUT...

INPUT is an image, a folder of images (sorted by name) or a video. The tracking parameters
are camera_node's (the ``camera_node`` section of ``--params-file``, then ``--set``), so what
passes here passes on the bench. Images are tracked one by one (each on its own); a video
frame by frame as camera_node tracks a camera (a new track is confirmed over
``confirm_frames`` frames, jumps are held back). Every frame prints
``{"input", "frame", "state", "reason", "tip_m", "backbone_m", "confidence", "ms"}``
(plane coordinates x, z of scan_base in metres; ``null`` when lost) on stdout; a one-line
summary goes to stderr. Errors are one line; exit 2 for bad input (a missing or unreadable
file, an image of another size than the calibration, a bad parameter).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from scan_ros.config import ConfigError, check_value, field_info, from_mapping, load_section
from scan_ros.hardware.camera.config import CameraNodeConfig
from scan_ros.hardware.camera.replay import IMAGE_SUFFIXES
from scan_ros.hardware.camera.source import quiet_opencv
from scan_ros.tracking.annotate import annotate
from scan_ros.tracking.calibration import CalibrationError, PlaneCalibration
from scan_ros.tracking.tracker import BackboneTracker, TrackerConfig, TrackResult

PROG = 'camera_track'
TRACKER_FIELDS = {f.name: default for f, default in field_info(TrackerConfig)}


class UsageError(ValueError):
    """Bad command-line input (exit 2)."""


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse hook
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('inputs', nargs='+', metavar='INPUT',
                        help='image, folder of images or video file')
    parser.add_argument('--calibration', required=True, metavar='FILE',
                        help='calibration YAML written by camera_calibrate')
    parser.add_argument('--params-file', metavar='FILE',
                        help='ROS parameter file; its camera_node section sets the tracking')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='a tracking parameter (camera_node), e.g. --set marker_color=red')
    parser.add_argument('--overlay', metavar='DIR',
                        help='write each frame annotated (walk, tip, state) into DIR')
    return parser


# --- parameters ---------------------------------------------------------------------------
def _parse_value(name: str, text: str, default: object) -> object:
    try:
        if isinstance(default, bool):
            lowered = text.strip().lower()
            if lowered not in ('true', 'false'):
                raise ValueError
            return lowered == 'true'
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float):
            return float(text)
    except ValueError:
        kind = {bool: 'true or false', int: 'an integer', float: 'a number'}[type(default)]
        raise UsageError(f'--set {name}: expected {kind}, got {text!r}') from None
    return text


def tracker_config(params_file: str | None, sets: Sequence[str]) -> TrackerConfig:
    """camera_node's tracking settings: the file's camera_node section, then ``--set``."""
    values: dict = {}
    if params_file:
        node = load_section(CameraNodeConfig, params_file, 'camera_node')
        values = {name: getattr(node, name) for name in TRACKER_FIELDS}
    for item in sets:
        name, sep, text = item.partition('=')
        name = name.strip()
        if not sep or not name:
            raise UsageError(f'--set needs NAME=VALUE, got {item!r}')
        if name not in TRACKER_FIELDS:
            raise UsageError(f'--set {name}: not a tracking parameter of camera_node '
                             f'(one of: {", ".join(TRACKER_FIELDS)})')
        value = _parse_value(name, text, TRACKER_FIELDS[name])
        try:
            values[name] = check_value(TrackerConfig, name, value, TRACKER_FIELDS[name])
        except ConfigError as exc:
            raise UsageError(f'--set {name}: {exc}') from None
    return from_mapping(TrackerConfig, values)


# --- inputs -------------------------------------------------------------------------------
def _is_image(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_SUFFIXES


def check_inputs(inputs: Sequence[str]) -> list[Path]:
    """Every INPUT exists; folders hold images. Bad ones are reported before any tracking."""
    out = []
    for text in inputs:
        path = Path(text)
        if not path.exists():
            raise UsageError(f'{text}: no such file or folder')
        if path.is_dir() and not any(_is_image(p) for p in path.iterdir()):
            raise UsageError(f'{text}: folder holds no images ({", ".join(IMAGE_SUFFIXES)})')
        out.append(path)
    return out


def frames(path: Path) -> Iterator[tuple[str, int, np.ndarray, float | None]]:
    """(input name, frame number, image, stamp [s] or None for stills) of one INPUT."""
    if path.is_dir():
        for n, file in enumerate(sorted(p for p in path.iterdir() if _is_image(p))):
            yield str(file), n, _read_image(file), None
        return
    if _is_image(path):
        yield str(path), 0, _read_image(path), None
        return
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UsageError(f'{path}: not an image or a video OpenCV can read')
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        n = 0
        while True:
            ok, image = cap.read()
            if not ok:
                break
            yield str(path), n, image, n / fps
            n += 1
        if n == 0:
            raise UsageError(f'{path}: a video with no frame OpenCV can decode')
    finally:
        cap.release()


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise UsageError(f'{path}: not an image OpenCV can read')
    return image


# --- output -------------------------------------------------------------------------------
def _xz(points: np.ndarray | None) -> list | None:
    if points is None:
        return None
    return [[round(float(p[0]), 7), round(float(p[2]), 7)] for p in np.atleast_2d(points)]


def record(name: str, n: int, res: TrackResult) -> dict:
    tip = _xz(res.tip_m)
    return {'input': name, 'frame': n, 'state': res.state, 'reason': res.reason,
            'tip_m': tip[0] if tip else None, 'backbone_m': _xz(res.backbone_m),
            'confidence': round(float(res.confidence), 3),
            'ms': round(1000.0 * res.duration_s, 3)}


def reason_kind(reason: str) -> str:
    """A lost reason without its figures, to count alike ones together."""
    head = reason.split(':')[0].split('(')[0]
    return re.sub(r'\s+', ' ', re.sub(r'[-+]?\d[\d.]*', '#', head)).strip()


def overlay_path(folder: Path, name: str, n: int, video: bool) -> Path:
    stem = Path(name).stem
    return folder / (f'{stem}_{n:06d}.png' if video else f'{stem}.png')


def run(args: argparse.Namespace) -> int:
    out, err = sys.stdout, sys.stderr
    try:
        cal = PlaneCalibration.load(args.calibration)
    except (ConfigError, CalibrationError) as exc:
        raise UsageError(str(exc)) from None
    tracker = BackboneTracker(cal, tracker_config(args.params_file, args.set))
    paths = check_inputs(args.inputs)
    folder = None
    if args.overlay:
        folder = Path(args.overlay)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f'{args.overlay}: cannot create ({exc.strerror})') from None
    count = tracked = 0
    times: list[float] = []
    reasons: collections.Counter = collections.Counter()
    for path in paths:
        tracker.reset()
        for name, n, image, stamp in frames(path):
            h, w = image.shape[:2]
            if (w, h) != (cal.width, cal.height):
                raise UsageError(f'{name}: image is {w}x{h} but the calibration is for '
                                 f'{cal.width}x{cal.height}')
            if stamp is None:
                t0 = time.perf_counter()
                res = tracker.measure(image)
                res.duration_s = time.perf_counter() - t0
            else:
                res = tracker.track(image, stamp)
            count += 1
            times.append(res.duration_s)
            if res.ok:
                tracked += 1
            else:
                reasons[reason_kind(res.reason)] += 1
            print(json.dumps(record(name, n, res)), file=out, flush=True)
            if folder is not None:
                target = overlay_path(folder, name, n, stamp is not None)
                text = f'{Path(name).name} frame {n}'
                if not cv2.imwrite(str(target), annotate(image, res, tracker.base_px, text)):
                    raise UsageError(f'{target}: cannot write the overlay')
    lost = ', '.join(f'{why} ({k})' for why, k in reasons.most_common(3))
    print(f'{PROG}: {tracked}/{count} frames tracked ({100.0 * tracked / max(count, 1):.1f} %), '
          f'mean {1000.0 * float(np.mean(times)) if times else 0.0:.2f} ms per frame'
          + (f'; lost: {lost}' if lost else ''), file=err)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    quiet_opencv()
    try:
        args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
        return run(args)
    except (UsageError, ConfigError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except BrokenPipeError:            # stdout closed early (| head): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == '__main__':
    sys.exit(main())

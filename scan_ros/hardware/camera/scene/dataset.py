"""The realistic validation set as cases: frame, ground truth, calibration, tracker settings.

    from scan_ros.hardware.camera.scene import dataset
    for case in dataset.cases('tune'):
        case.image, case.truth['tip_m'], case.calibration, case.tracker, case.label

:func:`cases` renders a split (deterministically); :func:`write` writes it to a folder
(JPEG frames as the camera sends them, one truth JSON per frame, the board images and
calibration files of every set-up, an ``index.json`` and a contact sheet per split) and
:func:`load` reads such a folder back, so a set rendered once can be used many times.

Truth is in ``scan_base`` metres (x, z): ``tip_m`` is the centre of the tube's end face on
the backbone axis, ``backbone_m`` the centreline from the base point (0, 0.005) to the tip
every 0.25 mm, ``backbone_39_m`` 39 points evenly spaced (like the tracker's default),
``marker.centre_m`` the marker centre on the axis (``surface_centre_m`` the painted dot's
centre on the tube surface, 3D). ``tip_px`` etc. are the true pixel positions.
``tracker`` holds what a bench user would set for the set-up (``TrackerConfig`` fields):
the marker's colour, diameter and offset, and the foreground polarity they see.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from scan_ros.hardware.camera.scene.calibrate import Calibration, calibrate
from scan_ros.hardware.camera.scene.session import Session, build
from scan_ros.hardware.camera.scene.shading import TUBE_NOTCHES
from scan_ros.hardware.camera.scene.splits import SPLITS, SetupSpec, setups
from scan_ros.tracking.calibration import PlaneCalibration

SCENE_VERSION = 2      # bump when the rendering changes: written sets then count as outdated


@dataclass
class Case:
    split: str
    setup: str
    index: int
    image: np.ndarray                 # BGR uint8 (the decoded MJPG frame)
    jpeg: bytes | None
    truth: dict
    calibration: PlaneCalibration | None    # from camera_calibrate checkerboard
    calibration_file: Path | None
    two_point: PlaneCalibration | None      # from camera_calibrate two-point
    two_point_file: Path | None
    tracker: dict                     # TrackerConfig fields a bench user would set
    conditions: dict
    label: str

    @property
    def name(self) -> str:
        return f'{self.split}/{self.setup}/{self.index:02d}'

    @property
    def marker_kind(self) -> str:
        m = self.truth.get('marker')
        return 'none' if m is None else m['kind']


def split_hash(split: str) -> str:
    """Changes whenever the split's definition or the renderer's version does."""
    text = repr((SCENE_VERSION, setups(split)))
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _tilt_deg(session: Session) -> float:
    f = session.camera.forward
    normal = np.array([0.0, 1.0, 0.0])
    return float(np.degrees(np.arccos(abs(f @ normal))))


def _roll_deg(session: Session) -> float:
    cam = session.camera
    up = cam.project(np.array([[0.0, 0.0, 0.005], [0.0, 0.0, 0.043]]))
    d = up[1] - up[0]
    return float(np.degrees(np.arctan2(d[0], -d[1])))


def foreground(image: np.ndarray, truth: dict, session: Session) -> str:
    """'dark' or 'bright': is the tube darker than the background next to it, as a user
    looking at the frame would judge?"""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    bb = np.asarray(truth['backbone_m'])[::4]
    cam = session.camera
    px = cam.project(np.column_stack([bb[:, 0], np.zeros(len(bb)), bb[:, 1]]))
    r_px = 0.0016 * cam.px_per_m_at(np.array([0.0, 0.0, 0.02]))
    inner = np.zeros(grey.shape, np.uint8)
    ring = np.zeros(grey.shape, np.uint8)
    pts = np.round(px).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(ring, [pts], False, 1, max(3, int(5 * r_px)))
    cv2.polylines(inner, [pts], False, 1, max(1, int(1.2 * r_px)))
    cv2.polylines(ring, [pts], False, 0, max(2, int(2.6 * r_px)))
    tube, around = grey[inner > 0], grey[ring > 0]
    if len(tube) == 0 or len(around) == 0:
        return 'dark'
    return 'dark' if np.median(tube) < np.median(around) else 'bright'


def _conditions(spec: SetupSpec, session: Session, truth: dict, quality: int) -> dict:
    w, h = spec.resolution
    return {
        'material': spec.material, 'notches': TUBE_NOTCHES[spec.material],
        'background': spec.background, 'background_offset_mm': abs(session.background.y_m) * 1e3,
        'light': spec.light, 'tilt_deg': round(_tilt_deg(session), 2),
        'roll_deg': round(_roll_deg(session), 1), 'view_from': spec.view_from,
        'lens': spec.lens, 'distractors': list(spec.distractors), 'holder': spec.holder,
        'marker': spec.marker, 'resolution': f'{w}x{h}',
        'bend_deg': round(truth['bending_deg'], 1),
        'motion_blur_mm': round(truth['motion_blur_mm'], 2),
        'border_mm': round(truth['border_mm'], 2),
        'tip_border_mm': round(truth['tip_border_mm'], 2),
        'jpeg_quality': quality, 'noise': spec.noise,
    }


def _label(split: str, spec: SetupSpec, index: int, cond: dict) -> str:
    extra = ','.join(spec.distractors) or 'no distractors'
    near = f', tip {cond["tip_border_mm"]:.1f} mm from the border' \
        if cond['tip_border_mm'] < 4.0 else ''
    blur = f', blur {cond["motion_blur_mm"]:.1f} mm' if cond['motion_blur_mm'] > 0 else ''
    return (f'{split}/{spec.name}/{index:02d}: {spec.material} ({cond["notches"]}) on '
            f'{spec.background}, light {spec.light}, tilt {cond["tilt_deg"]:.1f} deg, '
            f'roll {cond["roll_deg"]:.0f} deg, lens {spec.lens}, {extra}, holder {spec.holder}, '
            f'marker {spec.marker}, {cond["resolution"]}, bend {cond["bend_deg"]:+.0f} deg'
            f'{blur}{near}')


def _tracker_settings(session: Session, polarity: str) -> dict:
    settings = {'foreground': polarity, 'marker_color': 'none'}
    m = session.marker
    if m is not None:
        settings.update(marker_color=m.colour, marker_diameter_m=m.diameter_m,
                        marker_offset_m=m.offset_m)
    return settings


def setup_cases(split: str, spec: SetupSpec, folder: Path, samples: int = 8,
                frames: int | None = None, calibrated: bool = True) -> Iterator[Case]:
    """The cases of one set-up (calibration files go into ``folder``; without
    ``calibrated`` there are none and the cases' calibrations are None)."""
    session = build(spec, samples)
    cal: Calibration | None = calibrate(session, folder) if calibrated else None
    polarity = None
    for index in range(len(session.poses) if frames is None else min(frames, len(session.poses))):
        frame = session.frame(index)
        if polarity is None:
            polarity = foreground(frame.image, frame.truth, session)
        quality = session.frame_sensor(index).jpeg_quality
        cond = _conditions(spec, session, frame.truth, quality)
        tracker = _tracker_settings(session, polarity)
        files = (cal.checkerboard, cal.checkerboard_file, cal.two_point, cal.two_point_file) \
            if cal else (None, None, None, None)
        yield Case(split, spec.name, index, frame.image, frame.jpeg, frame.truth, *files,
                   tracker, cond, _label(split, spec, index, cond))


def cases(split: str, folder: str | Path | None = None, samples: int = 8,
          frames_per_setup: int | None = None, only: str | None = None,
          calibrated: bool = True) -> Iterator[Case]:
    """Render the cases of a split (``tune`` or ``held_out``). Calibration files are written
    into ``folder`` (a temporary folder when None, kept while the iterator lives).
    ``frames_per_setup`` limits each set-up to its first frames; ``only`` keeps the set-ups
    whose name contains it; ``calibrated=False`` skips the calibration."""
    if split not in SPLITS:
        raise ValueError(f'unknown split {split!r} (one of {", ".join(SPLITS)})')
    with tempfile.TemporaryDirectory(prefix='scan_scene_') as tmp:
        root = Path(folder) if folder is not None else Path(tmp)
        for spec in setups(split):
            if only and only not in spec.name:
                continue
            yield from setup_cases(split, spec, root / split / spec.name, samples,
                                   frames_per_setup, calibrated)


# --- folders --------------------------------------------------------------------------
def _case_record(case: Case, root: Path) -> dict:
    rel = Path(case.split) / case.setup
    return {
        'name': case.name, 'split': case.split, 'setup': case.setup, 'index': case.index,
        'image': str(rel / f'{case.index:02d}.jpg'),
        'calibration': str(case.calibration_file.relative_to(root)),
        'two_point_calibration': str(case.two_point_file.relative_to(root)),
        'tracker': case.tracker, 'conditions': case.conditions, 'label': case.label,
        'truth': case.truth,
    }


def contact_sheet(images: list[np.ndarray], columns: int = 8, width: int = 320) -> np.ndarray:
    tiles = []
    for img in images:
        h = int(round(img.shape[0] * width / img.shape[1]))
        tile = cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)
        canvas = np.zeros((int(width * 9 / 16), width, 3), np.uint8)
        canvas[:min(h, canvas.shape[0])] = tile[:canvas.shape[0]]
        tiles.append(canvas)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(rows)


def write(folder: str | Path, splits: tuple[str, ...] = SPLITS, samples: int = 8,
          frames_per_setup: int | None = None, progress=None, only: str | None = None
          ) -> dict[str, int]:
    """Render splits into ``folder``; returns the number of frames of each."""
    root = Path(folder)
    counts = {}
    for split in splits:
        records, thumbs = [], []
        for case in cases(split, root, samples, frames_per_setup, only):
            path = root / case.split / case.setup / f'{case.index:02d}'
            path.parent.mkdir(parents=True, exist_ok=True)
            if case.jpeg is not None:
                path.with_suffix('.jpg').write_bytes(case.jpeg)
            else:
                cv2.imwrite(str(path.with_suffix('.jpg')), case.image,
                            [cv2.IMWRITE_JPEG_QUALITY, 95])
            record = _case_record(case, root)
            path.with_suffix('.json').write_text(json.dumps(record, indent=1))
            records.append(record)
            thumbs.append(case.image)
            if progress is not None:
                progress(case)
        index = {'split': split, 'version': split_hash(split), 'frames': len(records),
                 'cases': [r['name'] for r in records]}
        (root / split / 'index.json').write_text(json.dumps(index, indent=1))
        if thumbs:
            cv2.imwrite(str(root / f'{split}_contact_sheet.jpg'), contact_sheet(thumbs),
                        [cv2.IMWRITE_JPEG_QUALITY, 85])
        counts[split] = len(records)
    return counts


def load(folder: str | Path, split: str, check_version: bool = True) -> Iterator[Case]:
    """Read a split written by :func:`write` (the frames decoded from their JPEG files)."""
    root = Path(folder)
    index_path = root / split / 'index.json'
    if not index_path.is_file():
        raise FileNotFoundError(f'{index_path}: no such file (write the set first)')
    index = json.loads(index_path.read_text())
    if check_version and index.get('version') != split_hash(split):
        raise ValueError(f'{index_path}: written by another version of the split definitions '
                         f'(re-write it)')
    cals: dict[str, tuple[PlaneCalibration, PlaneCalibration]] = {}
    for name in index['cases']:
        split_name, setup, idx = name.split('/')
        rec = json.loads((root / split_name / setup / f'{idx}.json').read_text())
        if setup not in cals:
            cals[setup] = (PlaneCalibration.load(root / rec['calibration']),
                           PlaneCalibration.load(root / rec['two_point_calibration']))
        data = (root / rec['image']).read_bytes()
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        yield Case(split, setup, int(idx), image, data, rec['truth'], cals[setup][0],
                   root / rec['calibration'], cals[setup][1], root / rec['two_point_calibration'],
                   rec['tracker'], rec['conditions'], rec['label'])

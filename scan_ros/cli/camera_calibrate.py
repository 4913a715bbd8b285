"""camera_calibrate: image pixels to the bending plane in metres, written as YAML.

    camera_calibrate checkerboard --image board.png --board 9x6 --square-m 0.004 \\
        --origin-px 640,610 --axis-px 640,300 -o calibration.yaml
    camera_calibrate two-point --device /dev/video0 --width 1280 --height 720 \\
        --origin-px 640,610 --axis-px 640,300 --distance-m 0.038 -o calibration.yaml

``--origin-px`` is the base point (where the flexible part leaves the robot base, scan_base
(0, 0.005) by default: see ``--origin-z-m``), ``--axis-px`` a point on the straight
manipulator's axis further up; +x is on the image side ``--x-side`` of that axis.
Checkerboard: the first image shows the board in the bending plane; with three or more
images (the board tilted differently) the lens is calibrated too. Every error is one line
on stderr and a non-zero exit status (2 bad input, 3 calibration or camera failure).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import cv2
import numpy as np

from scan_ros.cli.arguments import number
from scan_ros.config import ConfigError
from scan_ros.hardware.camera.source import CameraError, quiet_opencv
from scan_ros.hardware.camera.v4l2 import V4L2Source
from scan_ros.tracking.calibration import (
    X_SIDES,
    CalibrationError,
    PlaneCalibration,
    calibrate_checkerboard,
    calibrate_two_point,
)

PROG = 'camera_calibrate'


class UsageError(ValueError):
    """Bad command-line input."""


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse hook
        raise UsageError(message)


def _numbers(count: int, name: str):
    def parse(text: str) -> list[float]:
        try:
            values = [float(v) for v in text.replace(' ', '').split(',')]
        except ValueError:
            raise argparse.ArgumentTypeError(f'{name} must be {count} comma-separated numbers, '
                                             f'got {text!r}') from None
        if len(values) != count or not all(np.isfinite(values)):
            raise argparse.ArgumentTypeError(f'{name} must be {count} comma-separated numbers, '
                                             f'got {text!r}')
        return values
    return parse


def _positive(name: str):
    return number(name, 0.0, exclusive=True)


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'--board must look like 9x6 (inner corners), '
                                         f'got {text!r}') from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError('--board needs at least 2x2 inner corners')
    return cols, rows


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='method', required=True, parser_class=OneLineParser)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument('--image', action='append', default=[], metavar='FILE',
                       help='calibration image (repeat for more checkerboard views)')
        p.add_argument('--device', help='grab the (first) image from this V4L2 camera')
        p.add_argument('--width', type=int, default=1280, help='camera width (with --device)')
        p.add_argument('--height', type=int, default=720, help='camera height (with --device)')
        p.add_argument('--origin-px', type=_numbers(2, '--origin-px'), required=True,
                       metavar='U,V', help='image point of the base point')
        p.add_argument('--axis-px', type=_numbers(2, '--axis-px'), required=True,
                       metavar='U,V', help='image point further up the straight axis (+z)')
        p.add_argument('--origin-z-m', type=float, default=0.005,
                       help='z of the base point in scan_base [m] (default 0.005: the top of '
                       'the 5 mm robot base)')
        p.add_argument('--x-side', choices=X_SIDES, default='right',
                       help='image side of the axis +x lies on (z pointing up)')
        p.add_argument('-o', '--output', required=True, help='calibration YAML to write')

    cb = sub.add_parser('checkerboard', help='a checkerboard in the bending plane')
    common(cb)
    cb.add_argument('--board', type=_board, required=True, metavar='COLSxROWS',
                    help='inner corners, e.g. 9x6')
    cb.add_argument('--square-m', type=_positive('--square-m'), required=True,
                    help='side of one square [m]')
    cb.add_argument('--plane-offset-m', type=float, default=0.0,
                    help='bending plane in front of the board (toward the camera) [m]')
    tp = sub.add_parser('two-point', help='a scale from two image points')
    common(tp)
    tp.add_argument('--distance-m', type=_positive('--distance-m'),
                    help='distance between the origin and axis points [m]')
    tp.add_argument('--scale-px', type=_numbers(4, '--scale-px'), metavar='U1,V1,U2,V2',
                    help='two other image points a known distance apart')
    tp.add_argument('--scale-distance-m', type=_positive('--scale-distance-m'),
                    help='their distance [m]')
    return parser


def grab(device: str, width: int, height: int, warmup: int = 5) -> np.ndarray:
    """One fresh frame from a live camera (the first frames are often dark or stale)."""
    cam = V4L2Source(device, width, height)
    cam.open()
    try:
        frame = None
        for _ in range(warmup):
            frame = cam.read()
        for text in cam.warnings:
            print(f'{PROG}: warning: {device}: {text}', file=sys.stderr)
        return frame.image
    finally:
        cam.close()


def load_images(args: argparse.Namespace) -> tuple[list[np.ndarray], list[str]]:
    images, names = [], []
    if args.device:
        images.append(grab(args.device, args.width, args.height))
        names.append(args.device)
    for path in args.image:
        if not os.path.isfile(path):
            raise UsageError(f'{path}: no such file')
        image = cv2.imread(path, cv2.IMREAD_COLOR)
        if image is None:
            raise UsageError(f'{path}: not an image file OpenCV can read')
        images.append(image)
        names.append(path)
    if not images:
        raise UsageError('give --image FILE or --device DEV')
    return images, names


def shift_origin(cal: PlaneCalibration, z_m: float) -> PlaneCalibration:
    """Make the base point map to (0, z_m) instead of (0, 0)."""
    h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, z_m], [0.0, 0.0, 1.0]]) @ cal.homography
    return PlaneCalibration(cal.width, cal.height, h, cal.camera_matrix, cal.dist_coeffs,
                            cal.method, cal.rms_px, dict(cal.info, origin_z_m=z_m))


def run(args: argparse.Namespace) -> PlaneCalibration:
    images, names = load_images(args)
    h, w = images[0].shape[:2]
    if args.method == 'checkerboard':
        cols, rows = args.board
        cal = calibrate_checkerboard(images, cols, rows, args.square_m, args.origin_px,
                                     args.axis_px, args.x_side, args.plane_offset_m, names)
    else:
        if args.scale_px is not None and args.scale_distance_m is None:
            raise UsageError('--scale-px needs --scale-distance-m')
        if args.scale_px is None and args.distance_m is None:
            raise UsageError('two-point needs --distance-m (or --scale-px with '
                             '--scale-distance-m)')
        cal = calibrate_two_point(w, h, args.origin_px, args.axis_px, args.distance_m,
                                  args.scale_px, args.scale_distance_m, args.x_side)
    cal = shift_origin(cal, args.origin_z_m)
    cal.info['source'] = names[0]
    return cal


def main(argv: Sequence[str] | None = None) -> int:
    quiet_opencv()
    try:
        args = build_parser().parse_args(argv)
        cal = run(args)
        try:
            cal.save(args.output)
        except OSError as exc:
            raise UsageError(f'{args.output}: cannot write ({exc.strerror})') from None
    except (UsageError, ConfigError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except (CalibrationError, CameraError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 3
    mm_px = 1000.0 / cal.px_per_m((0.0, args.origin_z_m))
    extra = f', board reprojection {cal.rms_px:.3f} px' if cal.method == 'checkerboard' else ''
    lens = ', lens calibrated' if cal.camera_matrix is not None else ''
    print(f'wrote {args.output}: {cal.method} {cal.width}x{cal.height}, '
          f'{mm_px:.4f} mm/px at the base{extra}{lens}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

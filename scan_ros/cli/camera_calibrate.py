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
on stderr and a non-zero exit status (2 bad input, 3 calibration or camera failure):
numbers must be finite and plausible for a bench (distances up to 5 m), the base point in
the image and the other points at most an image size beyond its border (a negative
coordinate is read as a value: ``--axis-px -5,100`` works as ``--axis-px=-5,100``).

The two-point method is a similarity: it assumes the camera looks square at the bending
plane through a lens without distortion. A camera tilted by a few degrees already moves
the measured tip by tenths of a millimetre (docs/interfaces.md, camera_calibrate); on the
bench use the checkerboard method.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import cv2
import numpy as np

from scan_ros.cli.arguments import integer, join_negative_values, number, numbers, value_options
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
MAX_DISTANCE_M = 5.0      # longest distance or square side that can be meant on a bench [m]
MAX_OFFSET_M = 1.0        # farthest origin height or plane offset [m]
MIN_POINT_DISTANCE_PX = 5.0
MIN_SQUARE_M = 1e-4        # smallest checkerboard square that can be printed [m]
MIN_M_PER_PX, MAX_M_PER_PX = 1e-6, 2e-3   # plausible image scales of a bench camera


class UsageError(ValueError):
    """Bad command-line input."""


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse hook
        raise UsageError(message)


def _positive(name: str, maximum: float = MAX_DISTANCE_M):
    return number(name, 0.0, exclusive=True, unit='m', maximum=maximum)


def _metres(name: str):
    """A finite offset of at most ``MAX_OFFSET_M`` either way."""
    return number(name, -MAX_OFFSET_M, unit='m', maximum=MAX_OFFSET_M)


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
        p.add_argument('--width', type=integer('--width', 16, 8192), default=1280,
                       help='camera width (with --device)')
        p.add_argument('--height', type=integer('--height', 16, 8192), default=720,
                       help='camera height (with --device)')
        p.add_argument('--origin-px', type=numbers(2, '--origin-px'), required=True,
                       metavar='U,V', help='image point of the base point')
        p.add_argument('--axis-px', type=numbers(2, '--axis-px'), required=True,
                       metavar='U,V', help='image point further up the straight axis (+z)')
        p.add_argument('--origin-z-m', type=_metres('--origin-z-m'), default=0.005,
                       help='z of the base point in scan_base [m] (default 0.005: the top of '
                       'the 5 mm robot base)')
        p.add_argument('--x-side', choices=X_SIDES, default='right',
                       help='image side of the axis +x lies on (z pointing up)')
        p.add_argument('-o', '--output', required=True, help='calibration YAML to write')

    cb = sub.add_parser('checkerboard', help='a checkerboard in the bending plane')
    common(cb)
    cb.add_argument('--board', type=_board, required=True, metavar='COLSxROWS',
                    help='inner corners, e.g. 9x6')
    cb.add_argument('--square-m', type=number('--square-m', MIN_SQUARE_M, unit='m',
                                              maximum=1.0), required=True,
                    help='side of one square [m]')
    cb.add_argument('--plane-offset-m', type=_metres('--plane-offset-m'), default=0.0,
                    help='bending plane in front of the board (toward the camera) [m]')
    tp = sub.add_parser('two-point', help='a scale from two image points')
    common(tp)
    tp.add_argument('--distance-m', type=_positive('--distance-m'),
                    help='distance between the origin and axis points [m]')
    tp.add_argument('--scale-px', type=numbers(4, '--scale-px'), metavar='U1,V1,U2,V2',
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


def check_points(args: argparse.Namespace, width: int, height: int) -> None:
    """The base point must be in the image; the axis and scale points may lie beyond its
    border (a straight tip out of view, extrapolated) but by at most one image size;
    each pair of points must be far enough apart to give a direction or a scale."""
    points = [('--axis-px', args.axis_px)]
    scale = getattr(args, 'scale_px', None)
    if scale is not None:
        points += [('--scale-px', scale[:2]), ('--scale-px', scale[2:])]
    u, v = args.origin_px
    if not (0.0 <= u <= width - 1 and 0.0 <= v <= height - 1):
        raise UsageError(f'--origin-px {u:g},{v:g} is outside the {width}x{height} image (the '
                         'base point must be in view)')
    for name, (u, v) in points:
        if not (-width <= u <= 2 * width - 1 and -height <= v <= 2 * height - 1):
            raise UsageError(f'{name} {u:g},{v:g} is more than an image size outside the '
                             f'{width}x{height} image')
    pairs = [('--origin-px and --axis-px', args.origin_px, args.axis_px)]
    if scale is not None:
        pairs.append(('the two --scale-px points', scale[:2], scale[2:]))
    for name, a, b in pairs:
        if np.hypot(a[0] - b[0], a[1] - b[1]) < MIN_POINT_DISTANCE_PX:
            raise UsageError(f'{name} must be at least {MIN_POINT_DISTANCE_PX:g} px apart')


def check_scale(args: argparse.Namespace) -> None:
    """A two-point scale must be one a bench camera can have."""
    if args.scale_px is not None:
        a, b, metres = args.scale_px[:2], args.scale_px[2:], args.scale_distance_m
    else:
        a, b, metres = args.origin_px, args.axis_px, args.distance_m
    m_per_px = metres / float(np.hypot(a[0] - b[0], a[1] - b[1]))
    if not MIN_M_PER_PX <= m_per_px <= MAX_M_PER_PX:
        raise UsageError(f'the distance gives {1000 * m_per_px:.3g} mm per pixel; a bench '
                         f'camera sees {1000 * MIN_M_PER_PX:g} to {1000 * MAX_M_PER_PX:g} mm '
                         'per pixel')


def run(args: argparse.Namespace) -> PlaneCalibration:
    images, names = load_images(args)
    h, w = images[0].shape[:2]
    check_points(args, w, h)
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
        check_scale(args)
        cal = calibrate_two_point(w, h, args.origin_px, args.axis_px, args.distance_m,
                                  args.scale_px, args.scale_distance_m, args.x_side)
    cal = shift_origin(cal, args.origin_z_m)
    cal.info['source'] = names[0]
    return cal


def main(argv: Sequence[str] | None = None) -> int:
    quiet_opencv()
    try:
        parser = build_parser()
        argv = sys.argv[1:] if argv is None else list(argv)
        args = parser.parse_args(join_negative_values(argv, value_options(parser)))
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
    except cv2.error as exc:  # OpenCV refusing degenerate data: one line, no traceback
        lines = [line for line in str(exc).splitlines() if line.strip()] or ['failed']
        print(f'{PROG}: error: OpenCV: {lines[-1].strip()}', file=sys.stderr)
        return 3
    mm_px = 1000.0 / cal.px_per_m((0.0, args.origin_z_m))
    extra = f', board reprojection {cal.rms_px:.3f} px' if cal.method == 'checkerboard' else ''
    lens = ', lens calibrated' if cal.camera_matrix is not None else ''
    print(f'wrote {args.output}: {cal.method} {cal.width}x{cal.height}, '
          f'{mm_px:.4f} mm/px at the base{extra}{lens}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Write the realistic tracking validation set to a folder.

    python -m scan_ros.hardware.camera.scene OUT [--split tune|held_out|all]
        [--frames-per-setup N] [--samples N]

OUT/<split>/<setup>/NN.jpg are the frames (the camera's JPEG), NN.json their ground truth,
conditions, label and tracker settings; board_*.png and calibration_*.yaml the set-up's
checkerboard images and the calibration files camera_calibrate made from them;
OUT/<split>/index.json lists the cases and OUT/<split>_contact_sheet.jpg shows them all.
"""

from __future__ import annotations

import argparse
import sys
import time

from scan_ros.hardware.camera.scene.dataset import write
from scan_ros.hardware.camera.scene.splits import SPLITS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m scan_ros.hardware.camera.scene',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('out', help='folder to write into')
    parser.add_argument('--split', choices=SPLITS + ('all',), default='all')
    parser.add_argument('--frames-per-setup', type=int, default=None, metavar='N')
    parser.add_argument('--samples', type=int, default=8, metavar='N',
                        help='sub-pixel samples per pixel at edges (default 8)')
    args = parser.parse_args(argv)
    if args.frames_per_setup is not None and args.frames_per_setup < 1:
        parser.error('--frames-per-setup must be at least 1')
    if args.samples < 1:
        parser.error('--samples must be at least 1')
    splits = SPLITS if args.split == 'all' else (args.split,)
    start = time.perf_counter()
    counts = write(args.out, splits, args.samples, args.frames_per_setup,
                   progress=lambda case: print(case.label, file=sys.stderr))
    total = sum(counts.values())
    print(f'wrote {total} frames ({", ".join(f"{k} {v}" for k, v in counts.items())}) to '
          f'{args.out} in {time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())

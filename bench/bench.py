"""Benchmarks of the package: runs every bench/bench_*.py module's run() and prints the figures.

    python bench/bench.py          # a table
    python bench/bench.py --json   # one JSON object
    python bench/bench.py --only model,servo

Each module measures on one core of this machine; the targets are in the README.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def modules() -> list[Path]:
    return sorted(p for p in HERE.glob('bench_*.py'))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--only', default='', help='comma-separated areas, e.g. model,servo')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    wanted = {w.strip() for w in args.only.split(',') if w.strip()}
    figures: dict[str, float] = {}
    errors: dict[str, str] = {}
    for path in modules():
        area = path.stem[len('bench_'):]
        if wanted and area not in wanted:
            continue
        start = time.perf_counter()
        try:
            spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            figures.update(module.run())
        except Exception as exc:  # a failing benchmark must not hide the others
            errors[area] = f'{type(exc).__name__}: {exc}'
        if not args.json:
            print(f'# {area}: {time.perf_counter() - start:.1f} s', file=sys.stderr)
    if args.json:
        out = dict(figures)
        if errors:
            out['errors'] = errors
        print(json.dumps(out))
    else:
        for key, value in figures.items():
            print(f'{key:32s} {value:12.4g}')
        for area, text in errors.items():
            print(f'{area}: FAILED {text}')
    return 1 if errors else 0


if __name__ == '__main__':
    sys.exit(main())

"""Load-cell fault injection: wrong readings over 10^5 damaged frames per fault kind and display.

Every display family (scan_ros/hardware/loadcell/faults.py: DISPLAYS) streams 10^5 frames
of a bench-like tension signal at 9600 baud; one fault kind at a time damages one frame in
ten (bursts: 100 kB of random bytes every 5000 frames), and the damaged stream goes through
the parser and the gate tension_node uses, with its default parameters. A *wrong* reading
is one the display never sent. The seed is a held-out one, never used while the gate was
developed. Figures:

- ``tension_fault_frames``: frames sent, all runs;
- ``tension_fault_wrong``: wrong readings, every kind but flipped bits, every display
  (target 0);
- ``tension_fault_wrong_checksummed``: wrong readings of A12E, XK3190 STX and Modbus,
  every kind including flipped bits (target 0);
- ``tension_fault_wrong_bitflips_nochecksum``: wrong readings from one flipped bit per
  damaged frame on the formats without a checksum, ``confirm: jumps`` (a digit turned into
  another digit within what the cable can move is undetectable: the known limit);
- ``tension_fault_wrong_bitflips_changes``: the same with ``confirm: changes`` on a display
  that sends each reading twice (target 0);
- ``tension_fault_rejected``: frames the gate rejected (wrong layout) or held (jumps).

Run: ``scripts/dev.sh run python bench/bench_tension_faults.py`` (prints the table per kind
and display, then the figures); ``bench/bench.py --only tension_faults``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scan_ros.hardware.loadcell.faults import (  # noqa: E402
    DISPLAYS,
    FAULT_KINDS,
    FaultRun,
    run_case,
)

FRAMES = 100_000
SEED = 20250911                 # held out: not used while the gate was developed
RATE = 0.1
CHECKSUMMED = {'ascii_a12e', 'xk3190_stx', 'modbus_int32', 'modbus_float32'}
BIT_KINDS = ('bit_flips', 'mixed')      # mixed includes flipped bits


def cases(frames: int = FRAMES) -> list[tuple]:
    jumps = dict(rate=RATE, confirm='jumps')
    changes = dict(rate=RATE, confirm='changes', repeat=2)
    out = [(d, k, frames, SEED, jumps) for d in DISPLAYS for k in FAULT_KINDS]
    out += [(d, k, frames, SEED, changes) for d in DISPLAYS if d.name not in CHECKSUMMED
            for k in BIT_KINDS]
    return out


def table(results: list[tuple[str, FaultRun]]) -> list[str]:
    lines = [f'{"confirm":8s} {"display":19s} {"kind":17s} {"frames":>7s} {"damaged":>7s} '
             f'{"published":>9s} {"wrong":>5s} {"rejected":>8s} {"held":>6s} '
             f'{"malformed":>9s} {"worst_N":>8s}']
    for confirm, r in results:
        if r.frames == 0:
            continue
        lines.append(f'{confirm:8s} {r.display:19s} {r.kind:17s} {r.frames:7d} '
                     f'{r.faulted:7d} {r.published:9d} {r.wrong:5d} {r.rejected:8d} '
                     f'{r.held:6d} {r.malformed:9d} {r.worst_error_n:8.3f}')
    return lines


def run(show=None) -> dict[str, float]:
    start = time.perf_counter()
    workers = max(1, min(2, os.cpu_count() or 1))
    todo = cases()
    with ProcessPoolExecutor(workers) as pool:
        runs = list(pool.map(run_case, todo, chunksize=4))
    results = [(case[4]['confirm'], r) for case, r in zip(todo, runs, strict=True)]
    for line in table(results):
        print(line, file=show or sys.stderr)
    runs = [r for _, r in results if r.frames]
    jumps = [r for c, r in results if c == 'jumps' and r.frames]
    changes = [r for c, r in results if c == 'changes' and r.frames]
    bits = [r for r in jumps if r.kind in BIT_KINDS and r.display not in CHECKSUMMED]
    return {
        'tension_fault_frames': float(sum(r.frames for r in runs)),
        'tension_fault_wrong': float(sum(r.wrong for r in jumps if r.kind not in BIT_KINDS)),
        'tension_fault_wrong_checksummed': float(
            sum(r.wrong for r in jumps if r.display in CHECKSUMMED)),
        'tension_fault_wrong_bitflips_nochecksum': float(
            sum(r.wrong for r in bits if r.kind == 'bit_flips')),
        'tension_fault_wrong_bitflips_changes': float(sum(r.wrong for r in changes)),
        'tension_fault_rejected': float(sum(r.rejected + r.held for r in jumps)),
        'tension_fault_bench_s': time.perf_counter() - start,
    }


if __name__ == '__main__':
    print(json.dumps(run(show=sys.stdout)))

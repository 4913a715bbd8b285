"""Load-cell parser throughput: ``tension_parse_frames_per_s`` (target >= 10,000 frames/s).

The ASCII-line parser is fed a stream of Selleton/Kern-style status lines with varying
values, in 64-byte chunks (a serial read returns a few frames at a time), and the best of
three runs is reported so other load on the machine does not understate it.
Run: ``scripts/dev.sh run python bench/bench_tension.py``.
"""

from __future__ import annotations

import json
import time

from scan_ros.hardware.loadcell.emulator import encode_ascii_line
from scan_ros.hardware.loadcell.parsers import AsciiLineParser

FRAMES = 20000
CHUNK = 64


def _stream() -> bytes:
    lines = [encode_ascii_line((i % 997) * 0.013 - 3.0, 'kg', 3, stable=i % 7 != 0)
             for i in range(FRAMES)]
    return b''.join(lines)


def run() -> dict[str, float]:
    stream = _stream()
    chunks = [stream[i:i + CHUNK] for i in range(0, len(stream), CHUNK)]
    best = float('inf')
    for _ in range(3):
        parser = AsciiLineParser()
        parsed = 0
        start = time.perf_counter()
        for chunk in chunks:
            parsed += len(parser.feed(chunk))
        elapsed = time.perf_counter() - start
        if parsed != FRAMES or parser.frames != FRAMES or parser.malformed:
            raise RuntimeError(f'parser returned {parsed} events, {parser.frames} frames, '
                               f'{parser.malformed} malformed for {FRAMES} frames')
        best = min(best, elapsed)
    return {'tension_parse_frames_per_s': FRAMES / best}


if __name__ == '__main__':
    print(json.dumps(run()))

"""Load-cell parser throughput: ``tension_parse_frames_per_s`` (target >= 10,000 frames/s).

The ASCII-line parser is fed a stream of Selleton/Kern-style status lines with varying
values, in 64-byte chunks (a serial read returns a few frames at a time), and the best of
three runs is reported so other load on the machine does not understate it.
``tension_gate_frames_per_s``: the same with what tension_node does to every frame after
parsing (the force in N, the wire clock, the template and jump checks of
scan_ros/hardware/loadcell/gate.py).
Run: ``scripts/dev.sh run python bench/bench_tension.py``.
"""

from __future__ import annotations

import json
import time

from scan_ros.hardware.loadcell.emulator import encode_ascii_line
from scan_ros.hardware.loadcell.gate import ReadingGate, WireClock, frame_force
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
    gated = float('inf')
    for _ in range(3):
        parser, gate, clock = AsciiLineParser(), ReadingGate(), WireClock(10 / 9600)
        published = 0
        start = time.perf_counter()
        for i, chunk in enumerate(chunks):
            for frame in parser.feed(chunk):
                force, count = frame_force(frame, 'kg')
                published += gate.offer(frame, force, clock.stamp(frame.size, i * 0.001),
                                        count)
        gated = min(gated, time.perf_counter() - start)
        if published < 0.9 * FRAMES:
            raise RuntimeError(f'the gate published {published} of {FRAMES} clean frames')
    return {'tension_parse_frames_per_s': FRAMES / best,
            'tension_gate_frames_per_s': FRAMES / gated}


if __name__ == '__main__':
    print(json.dumps(run()))

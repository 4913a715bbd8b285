"""servo_scan_s: the default servo_scan (every MX-28 baud rate x both protocols x ids 0-31).

The bus is the emulator with wire timing and the factory return delay (500 us): two MX-28s
on Protocol 1.0 at 57 600 bit/s (how they leave the factory) and one MX-28(2.0) at
1 Mbit/s on the same port. The scan is servo_scan's own (ServoScanner, as the command runs
it); it must find exactly those three. The emulator runs in this process, one more Python
thread competing for the interpreter, so the figure errs high. Target: <= 30 s.

    python bench/bench_servo_scan.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

if __package__ in (None, ''):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scan_ros.cli.servo_scan import default_travel  # noqa: E402
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator  # noqa: E402
from scan_ros.hardware.dynamixel.scan import ServoScanner  # noqa: E402

EXPECTED = {('1.0', 57600, 1), ('1.0', 57600, 2), ('2.0', 1000000, 3)}


def scan_seconds() -> tuple[float, int]:
    """(wall time of one default scan, passes it made)."""
    factory = DynamixelEmulator('1.0', (1, 2), baud_rate=57600, wire_timing=True)
    newer = DynamixelEmulator('2.0', (3,), baud_rate=1000000, wire_timing=True)
    with factory.attach(newer):
        scanner = ServoScanner(factory.path, travel=default_travel())
        start = time.perf_counter()
        result = scanner.run()
        elapsed = time.perf_counter() - start
        writes = factory.counters['write_instructions'] + newer.counters['write_instructions']
    found = {(s.protocol, s.baud, s.servo_id) for s in result.servos}
    if found != EXPECTED:
        raise RuntimeError(f'bench: servo_scan found {sorted(found)}, expected '
                           f'{sorted(EXPECTED)}')
    if writes:
        raise RuntimeError(f'bench: servo_scan sent {writes} write instructions')
    return elapsed, len(scanner.plan())


def run() -> dict[str, float]:
    seconds, passes = scan_seconds()
    return {'servo_scan_s': round(seconds, 2), 'servo_scan_passes': passes}


if __name__ == '__main__':
    for name, value in run().items():
        print(f'{name}: {value}')

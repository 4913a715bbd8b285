"""servo_loop_hz: cycles per second of servo_node's bus loop, two servos at 1 Mbps.

Each cycle is what servo_node's bus thread runs (ServoLoop.cycle: one BULK_READ / SYNC_READ
of the servos' state, the safety rules, one SYNC_WRITE of goals) through the real
DynamixelBus and dynamixel_sdk, against the emulator with its wire timing and a 0 us return
delay, unthrottled (the node then sleeps to its rate_hz). The emulator runs in this process
(one more Python thread competing for the interpreter), so the figure errs low.

    python bench/bench_servo.py
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

if __package__ in (None, ''):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scan_ros.control.servo_loop import ServoLoop, ServoNodeConfig  # noqa: E402
from scan_ros.hardware.dynamixel.bus import DynamixelBus  # noqa: E402
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator  # noqa: E402

BAUD = 1000000
DURATION_S = 2.0


def loop_hz(protocol: float, duration_s: float = DURATION_S) -> float:
    """Measured cycles per second of ServoLoop on ``protocol``, two servos moving."""
    with DynamixelEmulator(protocol, (1, 2), baud_rate=BAUD, return_delay_s=0.0,
                           wire_timing=True) as emu:
        cfg = ServoNodeConfig(port=emu.path, protocol=protocol, baud_rate=BAUD,
                              return_delay_s=0.0, require_tension=False, torque_on_start=True)
        loop = ServoLoop(DynamixelBus(cfg), cfg, list(cfg.servo_names), list(cfg.cable_names))
        loop.running = True
        if not loop.connect():
            raise RuntimeError(f'bench: cannot reach the emulator: {loop.last_error}')
        try:
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < duration_s:
                if n % 20 == 0:         # a new goal every 20 cycles, as a trajectory would
                    loop.command_positions({'servo_a': 0.5 * math.sin(n / 200.0),
                                            'servo_b': 0.3 * math.cos(n / 200.0)})
                if loop.cycle() is not None:
                    n += 1
            elapsed = time.perf_counter() - start
            if loop.comm_errors:
                raise RuntimeError(f'bench: {loop.comm_errors} failed cycles')
        finally:
            loop.safe_stop()
    return n / elapsed


def run() -> dict[str, float]:
    return {'servo_loop_hz': round(loop_hz(1.0), 1),
            'servo_loop_hz_protocol2': round(loop_hz(2.0), 1)}


if __name__ == '__main__':
    for name, value in run().items():
        print(f'{name}: {value}')

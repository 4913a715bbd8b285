"""tension_probe against the display emulator: every family at every common baud rate.

Each supported family (ascii_line in its three styles, XK3190 STX and the two '=' formats,
Modbus RTU int32 and float32) is emulated at 1200, 2400, 4800, 9600, 19200, 38400, 57600
and 115200 baud with the emulator's wire model (another rate than the display's gives the
bit-level framing garbage a UART would receive). The probe runs with its defaults; a run
counts as identified when format, baud, decimals and unit (or the Modbus slave and
layout) are the emulated ones. Figures: ``tension_probe_s`` (slowest run; target <= 20 s),
``tension_probe_<family>_s`` (slowest per family), ``tension_probe_identified`` (share of
runs identified correctly; target 1).

Run: ``scripts/dev.sh run python bench/bench_tension_probe.py``.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scan_ros.cli import tension_probe  # noqa: E402
from scan_ros.hardware.loadcell.emulator import (  # noqa: E402
    LoadCellEmulator,
    SettableTensionSource,
)
from scan_ros.hardware.loadcell.parsers import RegisterFormat  # noqa: E402

BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)
FAMILIES = {
    'ascii_status': dict(fmt='ascii_line', unit='kg', decimals=3),
    'ascii_a12e': dict(fmt='ascii_line', ascii_style='a12e', unit='kg', decimals=3),
    'ascii_plain': dict(fmt='ascii_line', ascii_style='plain', unit='N', decimals=2),
    'xk3190_stx': dict(fmt='xk3190_stx', unit='kg', decimals=2),
    'xk3190_eq_reversed': dict(fmt='xk3190_eq_reversed', unit='kg', decimals=3),
    'xk3190_eq': dict(fmt='xk3190_eq', unit='kg', decimals=1),
    'modbus_int32': dict(fmt='modbus_rtu', register_format=RegisterFormat('int32', 'CDAB', 2),
                         slaves={3: {0: 'cable_a', 2: 'cable_b'}}),
    'modbus_float32': dict(fmt='modbus_rtu', register_format=RegisterFormat('float32', 'ABCD'),
                           slaves={1: {0: 'cable_a'}, 2: {0: 'cable_b'}}),
}


def probe_once(family: str, baud: int) -> tuple[bool, float, str]:
    spec = dict(FAMILIES[family])
    source = SettableTensionSource({'cable_a': 3.1416, 'cable_b': 1.2345})
    channel = None if spec['fmt'] == 'modbus_rtu' else 'cable_a'
    emu = LoadCellEmulator(source, channel, rate_hz=50.0, baud=baud, **spec).start()
    out, err = io.StringIO(), io.StringIO()
    try:
        start = time.monotonic()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = tension_probe.main(['--port', emu.path, '--json'])
        seconds = time.monotonic() - start
    finally:
        emu.stop()
    if code == 2:
        raise RuntimeError(f'{family} at {baud}: {err.getvalue().strip()}')
    result = json.loads(out.getvalue())
    ok = result['format'] == spec['fmt'] and result['baud'] == baud
    if spec['fmt'] == 'modbus_rtu':
        rf = spec['register_format']
        modbus = result['modbus'] or {}
        ok = ok and (modbus.get('value_type'), modbus.get('word_order'),
                     modbus.get('slave_id')) == (rf.value_type, rf.word_order,
                                                 min(spec['slaves']))
    else:
        ok = ok and result['decimals'] == spec['decimals']
        in_frame = spec['fmt'] == 'ascii_line'
        ok = ok and result['unit'] == (spec['unit'] if in_frame else 'kg')
    return ok, seconds, json.dumps(result)[:200]


def run(show=None) -> dict[str, float]:
    figures: dict[str, float] = {}
    identified = total = 0
    slowest = 0.0
    for family in FAMILIES:
        worst = 0.0
        for baud in BAUDS:
            ok, seconds, summary = probe_once(family, baud)
            total += 1
            identified += ok
            worst = max(worst, seconds)
            print(f'{family:19s} {baud:6d} baud  {seconds:5.1f} s  '
                  f'{"ok" if ok else "WRONG " + summary}', file=show or sys.stderr)
        figures[f'tension_probe_{family}_s'] = worst
        slowest = max(slowest, worst)
    figures['tension_probe_s'] = slowest
    figures['tension_probe_identified'] = identified / total
    return figures


if __name__ == '__main__':
    print(json.dumps(run(show=sys.stdout)))

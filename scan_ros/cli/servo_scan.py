"""servo_scan: find the Dynamixel servos on a port (ids, baud rate, protocol, mode), read-only.

    servo_scan --port /dev/ttyUSB0                       # 1 Mbit/s first, both protocols, ids 0-31
    servo_scan --port /dev/ttyUSB0 --protocol 1.0 --baud 57600 --ids 0-252 --json

Pings every baud rate the MX-28 offers (or those given) with Protocol 2.0 (a broadcast ping)
and Protocol 1.0 (one ping per id), then reads what each servo that answered reports, and
prints it with warnings about what servo_node would refuse and a servo_node parameter
block. It only sends PING and READ: nothing is written to a servo. Progress goes to stderr.
Exit 0 with servos found, 1 with none, 2 for bad arguments or a port that cannot be opened.
"""

from __future__ import annotations

import json
import math
import os
import sys
from argparse import ArgumentTypeError
from collections.abc import Sequence
from pathlib import Path

from scan_ros.cli.arguments import OneLineParser, UsageError
from scan_ros.control.servo_loop import ServoNodeConfig
from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import servo_modes
from scan_ros.hardware.dynamixel.bus import ftdi_latency_warning
from scan_ros.hardware.dynamixel.config import SDK_BAUD_RATES
from scan_ros.hardware.dynamixel.scan import (
    DEFAULT_IDS,
    MAX_ID,
    PROTOCOLS,
    UNREACHABLE_BAUDS,
    FoundServo,
    ScanResult,
    ServoScanner,
)
from scan_ros.hardware.interfaces import DeviceError

PROG = 'servo_scan'
BY_ID_DIR = '/dev/serial/by-id'
SAME_ID_NOTE = ('two servos with the same id answer as one (their replies collide or '
                'coincide): a scan cannot tell, so count the servos on the bench')


def _ids(text: str) -> tuple[int, int]:
    lo, sep, hi = text.partition('-')
    try:
        first, last = int(lo), int(hi) if sep else int(lo)
    except ValueError:
        raise ArgumentTypeError(f'--ids: expected A-B (e.g. 0-31), got {text!r}') from None
    if not 0 <= first <= last <= MAX_ID['1.0']:
        raise ArgumentTypeError(f'--ids: need 0 <= A <= B <= {MAX_ID["1.0"]}, got {text!r}')
    return first, last


def _baud(text: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise ArgumentTypeError(f'--baud: expected a number in bit/s, got {text!r}') from None
    if baud not in SDK_BAUD_RATES:
        raise ArgumentTypeError(f'--baud: {baud} is not a rate dynamixel_sdk can set '
                         f'({", ".join(str(b) for b in SDK_BAUD_RATES)})')
    return baud


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('--port', required=True, help='serial port of the bus, e.g. '
                        '/dev/ttyUSB0 or /dev/serial/by-id/...')
    parser.add_argument('--protocol', choices=('1.0', '2.0', 'both'), default='both',
                        help='Dynamixel protocol(s) to try (default both)')
    parser.add_argument('--baud', type=_baud, nargs='+', metavar='B',
                        help='baud rates to try [bit/s] (default: every rate the MX-28 '
                        'firmware offers that dynamixel_sdk can set, 1000000 first)')
    parser.add_argument('--ids', type=_ids, default=DEFAULT_IDS, metavar='A-B',
                        help='ids to ping (default 0-31; 0-252 for all)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def default_travel() -> servo_modes.Travel:
    """servo_node's default goal range for a servo (config/real_rig.yaml has the same)."""
    cfg = ServoNodeConfig()
    return servo_modes.Travel(cfg.position_min_rad, cfg.position_max_rad,
                              cfg.zero_offsets_rad[0], cfg.directions[0])


def stable_name(port: str, by_id_dir: str = BY_ID_DIR) -> str | None:
    """The /dev/serial/by-id/... link that points at ``port``, if there is one."""
    try:
        links = sorted(Path(by_id_dir).iterdir())
    except OSError:
        return None
    target = os.path.realpath(port)
    for link in links:
        if os.path.realpath(link) == target and str(link) != port:
            return str(link)
    return None


def _num(value: float | None, digits: int = 4) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, digits)


def servo_json(s: FoundServo) -> dict:
    return {'protocol': float(s.protocol), 'baud': s.baud, 'id': s.servo_id,
            'model': s.model, 'model_name': s.model_name, 'firmware': s.firmware,
            'mode': s.mode,
            'limits_rad': None if s.limits_rad is None else [_num(v) for v in s.limits_rad],
            'torque': s.torque, 'position_rad': _num(s.position_rad), 'errors': s.errors,
            'temperature_c': _num(s.temperature_c, 1), 'voltage_v': _num(s.voltage_v, 1),
            'warnings': s.warnings}


def result_json(result: ScanResult) -> dict:
    return {'servos': [servo_json(s) for s in result.servos],
            'scanned': {'bauds': result.bauds,
                        'protocols': [float(p) for p in result.protocols],
                        'ids': list(result.ids)},
            'seconds': round(result.seconds, 2)}


def _describe(s: FoundServo) -> list[str]:
    head = f'id {s.servo_id}: protocol {s.protocol} at {s.baud} bit/s'
    if s.model is not None:
        head += f', {s.model_name} (model {s.model})'
    if s.firmware is not None:
        head += f', firmware {s.firmware}'
    lines = [head]
    if s.mode is not None:
        lo, hi = s.limits_rad
        unit = ct.RAD_PER_COUNT
        lines.append(
            f'    mode {s.mode}, limits {lo:.3f}..{hi:.3f} rad (counts {round(lo / unit)}..'
            f'{round(hi / unit)}), torque {"on" if s.torque else "off"}, position '
            f'{s.position_rad:.4f} rad (count {round(s.position_rad / unit)}), '
            f'{s.temperature_c:.0f} degC, {s.voltage_v:.1f} V, '
            f'hardware errors: {", ".join(s.errors) or "none"}')
    lines += [f'    warning: {w}' for w in s.warnings]
    return lines


def yaml_blocks(result: ScanResult) -> list[str]:
    """A servo_node parameter block per (protocol, baud) group of usable servos."""
    groups: dict[tuple[str, int], list[int]] = {}
    for s in result.servos:
        if s.usable:
            groups.setdefault((s.protocol, s.baud), []).append(s.servo_id)
    port = result.port
    stable = stable_name(port)
    blocks = []
    if len(groups) > 1:
        blocks.append('# servo_node drives one protocol and baud rate: set every servo to the '
                      f'same in {servo_modes.FIX_TOOL}, or run one servo_node per group')
    for (protocol, baud), ids in groups.items():
        lines = [f'# {len(ids)} MX-28 on protocol {protocol} at {baud} bit/s']
        if len(ids) != len(ServoNodeConfig().servo_ids):
            lines.append('# servo_names, cable_names, zero_offsets_rad and directions need '
                         'one entry per servo id too')
        lines += ['/**/servo_node:', '  ros__parameters:',
                  f'    port: {stable or port}' + (f'   # {port}' if stable else ''),
                  f'    baud_rate: {baud}', f'    protocol: {protocol}',
                  f'    servo_ids: [{", ".join(str(i) for i in ids)}]']
        blocks.append('\n'.join(lines))
    return blocks


def _tried(result: ScanResult) -> str:
    ids = f'{result.ids[0]}-{result.ids[1]}'
    return (f'protocols {", ".join(result.protocols)} at '
            f'{", ".join(str(b) for b in result.bauds)} bit/s, ids {ids}')


def report(result: ScanResult, warning: str | None) -> str:
    out = []
    if warning:
        out.append(f'note: {warning}')
    if not result.servos:
        unreachable = ', '.join(f'{b} (protocol {p})' for p in result.protocols
                                for b in UNREACHABLE_BAUDS[p])
        out.append(f'no servo answered on {result.port}: {_tried(result)} '
                   f'({result.seconds:.1f} s).')
        out.append('Check the servo power (12 V) and the wiring, that no other program has '
                   'the port open, and the ids; servos at ' + unreachable + ' cannot be '
                   'reached through dynamixel_sdk (use Dynamixel Wizard).')
        return '\n'.join(out)
    n = len(result.servos)
    out.append(f'{n} servo{"s" if n != 1 else ""} on {result.port} ({_tried(result)}, '
               f'{result.seconds:.1f} s):')
    for s in result.servos:
        out += _describe(s)
    out.append(f'note: {SAME_ID_NOTE}')
    blocks = yaml_blocks(result)
    if blocks:
        out.append('')
        out.append('servo_node parameters (config/real_rig.yaml; fix the warnings first):')
        out += blocks
    return '\n'.join(out)


class _Progress:
    """One progress line on stderr, rewritten in place on a terminal."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.used = False

    def __call__(self, text: str) -> None:
        line = f'{PROG}: {text}'
        if self.tty:
            self.stream.write('\r' + line + '\x1b[K')
        else:
            self.stream.write(line + '\n')
        self.stream.flush()
        self.used = True

    def done(self) -> None:
        if self.tty and self.used:
            self.stream.write('\r\x1b[K')
            self.stream.flush()


def main(argv: Sequence[str] | None = None) -> int:
    progress = _Progress()
    try:
        args = build_parser().parse_args(argv)
        protocols = PROTOCOLS if args.protocol == 'both' else (args.protocol,)
        scanner = ServoScanner(args.port, protocols, args.baud, args.ids,
                               travel=default_travel(), progress=progress)
        result = scanner.run()
    except UsageError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except DeviceError as exc:
        progress.done()
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        progress.done()
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    progress.done()
    try:
        if args.json:
            print(json.dumps(result_json(result)))
        else:
            print(report(result, ftdi_latency_warning(args.port)))
    except BrokenPipeError:
        pass
    return 0 if result.servos else 1


if __name__ == '__main__':
    sys.exit(main())

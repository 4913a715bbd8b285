"""tension_probe: find out what a load-cell force display sends, and how to configure tension_node.

    tension_probe --port /dev/ttyUSB1                  # every common baud rate, parity none
    tension_probe --port /dev/ttyUSB1 --baud 9600 --parity even --seconds 3 --json
    tension_probe --port /dev/ttyUSB1 --modbus-ids 1-32

Listens at each baud rate (9600 first, then 19200, 4800, 38400, 2400, 57600, 115200 and
1200, or those given), shows what arrives (text and hex) and reads it as every format
tension_node supports; a format counts only with at least 5 frames in a row in one template
(length, layout, decimals). If nothing streams it polls Modbus RTU slaves (functions 3 and
4, registers 0-9) and reports those that answer with a valid CRC. It prints the format,
baud rate, unit, decimals, frame rate, the flags seen, the last value in newtons and a
tension_node parameter block; when nothing fits it says so, with what arrived. Only
Modbus read requests are ever sent. Progress goes to stderr.
Exit 0 when the display is identified, 1 when not, 2 for bad arguments or a port that
cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import serial

from scan_ros import names
from scan_ros.cli.arguments import OneLineParser, UsageError
from scan_ros.hardware.loadcell.diagnosis import printable, text_fraction
from scan_ros.hardware.loadcell.identify import (
    Layout,
    StreamFit,
    best_fit,
    choose_layout,
    fit_all,
    register_layouts,
)
from scan_ros.hardware.loadcell.parsers import (
    Frame,
    FrameError,
    ModbusReplyParser,
    RegisterFormat,
    modbus_read_request,
)
from scan_ros.hardware.loadcell.units import to_newtons

PROG = 'tension_probe'
STREAM_BAUDS = (9600, 19200, 4800, 38400, 2400, 57600, 115200, 1200)
MODBUS_BAUDS = (9600, 19200, 115200, 38400, 57600, 4800, 2400, 1200)
PARITIES = {'none': serial.PARITY_NONE, 'even': serial.PARITY_EVEN, 'odd': serial.PARITY_ODD}
MODBUS_REGISTERS = range(0, 10, 2)      # the value pairs tried on a slave that answers
ASSUMED_UNIT = 'kg'                     # tension_node's default when frames name none
TEXT_LIKE = 0.9                         # share of text bytes of a stream at the right baud
GARBAGE = 0.6                           # below this a stream is framing garbage
REPLY_MARGIN_S = 0.05                   # a slave's turn-around time


def _baud(text: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'--baud: expected an integer, got {text!r}') from None
    if not 50 <= baud <= 4_000_000:
        raise argparse.ArgumentTypeError(f'--baud: {baud} is not a serial baud rate')
    return baud


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'--seconds: expected a number, got {text!r}') from None
    if not 0.1 <= value <= 60.0:
        raise argparse.ArgumentTypeError(f'--seconds: must be 0.1 to 60, got {text}')
    return value


def _ids(text: str) -> tuple[int, int]:
    lo, sep, hi = text.partition('-')
    try:
        first, last = int(lo), int(hi) if sep else int(lo)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'--modbus-ids: expected A-B (e.g. 1-10), got {text!r}') from None
    if not 1 <= first <= last <= 247:
        raise argparse.ArgumentTypeError(f'--modbus-ids: need 1 <= A <= B <= 247, got {text!r}')
    return first, last


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('--port', required=True, help='serial port of the display')
    parser.add_argument('--baud', type=_baud, nargs='+', metavar='B',
                        help=f'baud rates to try (default: {" ".join(map(str, STREAM_BAUDS))})')
    parser.add_argument('--parity', choices=tuple(PARITIES), default='none',
                        help='parity, 8 data bits (default none)')
    parser.add_argument('--seconds', type=_seconds, default=1.5,
                        help='longest listen per baud rate (default 1.5)')
    parser.add_argument('--modbus-ids', type=_ids, default=(1, 10), metavar='A-B',
                        help='Modbus slave ids to poll when nothing streams (default 1-10)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


# ---- listening ---------------------------------------------------------------------------

@dataclass
class Listen:
    """What arrived at one baud rate."""

    baud: int
    data: bytes = b''
    seconds: float = 0.0
    fits: list[StreamFit] = field(default_factory=list)

    @property
    def text(self) -> float:
        return text_fraction(self.data)

    @property
    def best(self) -> StreamFit | None:
        return best_fit(self.fits)[0]


@dataclass
class ModbusFind:
    """A slave that answered a read with a valid CRC."""

    baud: int
    slave_id: int
    function: int
    register: int
    data: bytes = b''             # the four value bytes, or b'' for an exception
    exception: int = 0

    @property
    def layout(self) -> tuple[Layout | None, str]:
        return choose_layout(self.data) if self.data else (None, f'exception {self.exception}')


def _progress(text: str) -> None:
    print(f'{PROG}: {text}', file=sys.stderr, flush=True)


def _set_baud(port: serial.Serial, baud: int) -> None:
    port.baudrate = baud
    time.sleep(0.02)                 # bytes already under way at the old rate
    port.reset_input_buffer()


def listen(port: serial.Serial, baud: int, seconds: float) -> Listen:
    """Capture at ``baud`` for up to ``seconds``; stops early once a format fits clearly
    or the bytes are clearly framing garbage."""
    _set_baud(port, baud)
    heard = Listen(baud)
    chunks = bytearray()
    start = time.monotonic()
    next_check = start + 0.3
    while True:
        now = time.monotonic()
        if now - start >= seconds:
            break
        data = port.read(4096)
        if data:
            chunks += data
        else:
            time.sleep(0.01)
        if now >= next_check:
            next_check = now + 0.1
            if len(chunks) >= 48 and text_fraction(bytes(chunks[-48:])) < GARBAGE:
                break
            if now - start >= 0.5:
                fit = best_fit(fit_all(bytes(chunks)))[0]
                if fit is not None and fit.consecutive >= 8:
                    break
    heard.seconds = time.monotonic() - start
    heard.data = bytes(chunks)
    heard.fits = fit_all(heard.data)
    return heard


def poll_modbus(port: serial.Serial, bauds: Sequence[int], ids: tuple[int, int],
                deadline: float) -> list[ModbusFind]:
    """Slaves that answer a read of registers 0-1, then the value pairs of registers 0-9
    of each. Function 3 at every baud rate first (a slave without it answers with an
    exception, which finds it too), then function 4; one baud rate per bus, so the scan
    stops at the first rate where a slave answers."""
    for function in (3, 4):
        for baud in bauds:
            if time.monotonic() > deadline:
                return []
            _progress(f'polling Modbus slaves {ids[0]}-{ids[1]} (function {function}) '
                      f'at {baud} baud')
            _set_baud(port, baud)
            silent = [s for s in range(ids[0], ids[1] + 1)
                      if _read(port, baud, s, function, 0) is None]
            if len(silent) <= ids[1] - ids[0]:       # a slave answers at this rate:
                silent = [s for s in silent             # a late reply is not a missing slave
                          if _read(port, baud, s, function, 0) is None]
            slaves = [s for s in range(ids[0], ids[1] + 1) if s not in silent]
            if slaves:
                return [find for slave in slaves for fn in (3, 4)
                        for find in _registers(port, baud, slave, fn)]
    return []


def _registers(port: serial.Serial, baud: int, slave: int, function: int) -> list[ModbusFind]:
    """What ``slave`` holds in the value pairs of registers 0-9 (or its exception)."""
    finds = [_read(port, baud, slave, function, register)
             or _read(port, baud, slave, function, register)        # once more if late
             for register in MODBUS_REGISTERS]
    values = [f for f in finds if f is not None and not f.exception]
    if values:
        return values
    return [f for f in finds[:1] if f is not None]


def _read(port: serial.Serial, baud: int, slave: int, function: int,
          register: int) -> ModbusFind | None:
    request = modbus_read_request(slave, function, register)
    parser = ModbusReplyParser(RegisterFormat())
    port.reset_input_buffer()
    port.write(request)
    parser.expect(slave, function, 2, request)
    deadline = time.monotonic() + (len(request) + 9) * 11.0 / baud + REPLY_MARGIN_S
    while time.monotonic() < deadline:
        data = port.read(256)
        if not data:
            time.sleep(0.001)
            continue
        before = parser.replies
        events = parser.feed(data)
        if parser.replies > before:
            for event in events:
                if isinstance(event, Frame):
                    return ModbusFind(baud, slave, function, register,
                                      parser.last_reply[3:7])
                if isinstance(event, FrameError) and 'exception' in event.message:
                    return ModbusFind(baud, slave, function, register,
                                      exception=parser.last_reply[2])
        if not parser.waiting:
            return None
    return None


# ---- the report --------------------------------------------------------------------------

@dataclass
class Report:
    port: str
    parity: str
    listens: list[Listen]
    modbus: list[ModbusFind]
    seconds: float
    modbus_bauds: list[int] = field(default_factory=list)     # polled, when nothing streamed
    modbus_ids: tuple[int, int] = (1, 10)

    @property
    def identified(self) -> Listen | None:
        for heard in self.listens:
            if heard.best is not None:
                return heard
        return None

    @property
    def modbus_value(self) -> tuple[ModbusFind, Layout] | None:
        for find in self.modbus:
            layout = find.layout[0]
            if layout is not None:
                return find, layout
        return None

    def as_json(self) -> dict[str, object]:
        heard = self.identified
        out: dict[str, object] = {
            'format': None, 'baud': None, 'parity': self.parity, 'unit': None,
            'decimals': None, 'rate_hz': None, 'last_n': None, 'modbus': None,
            'candidates': [], 'seconds': round(self.seconds, 2)}
        if heard is not None:
            fit = heard.best
            unit = fit.unit or ASSUMED_UNIT
            out.update(format=fit.format, baud=heard.baud, unit=unit, decimals=fit.decimals,
                       rate_hz=round(fit.frames / max(heard.seconds, 1e-3), 1),
                       last_n=_newtons(fit.last_value, unit))
            out['candidates'] = [dict(f.as_dict(), baud=heard.baud) for f in heard.fits
                                 if f.frames]
        elif self.modbus:
            chosen = self.modbus_value
            out['candidates'] = [_modbus_dict(f) for f in self.modbus]
            if chosen is not None:
                find, layout = chosen
                out.update(format='modbus_rtu', baud=find.baud, unit=ASSUMED_UNIT,
                           rate_hz=None)
                if layout.value_type == 'float32':
                    out['last_n'] = _newtons(layout.value, ASSUMED_UNIT)
                out['modbus'] = {'slave_id': find.slave_id, 'function': find.function,
                                 'register': find.register,
                                 'value_type': layout.value_type,
                                 'word_order': layout.word_order}
        return out


def _newtons(value: float | None, unit: str) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(to_newtons(value, unit), 6)


def _modbus_dict(find: ModbusFind) -> dict[str, object]:
    layout, why = find.layout
    return {'format': 'modbus_rtu', 'baud': find.baud, 'slave_id': find.slave_id,
            'function': find.function, 'register': find.register,
            'raw_hex': find.data.hex(' ') if find.data else None,
            'exception': find.exception or None,
            'layout': layout.as_dict() if layout else None, 'note': why or None,
            'readings': [la.as_dict() for la in register_layouts(find.data)]
            if find.data else []}


def _hexdump(data: bytes, limit: int = 64) -> str:
    return ' '.join(f'{b:02x}' for b in data[:limit]) + (' ...' if len(data) > limit else '')


def _flags(fit: StreamFit) -> str:
    parts = []
    if fit.stable_seen:
        parts.append('stable/unstable flag (' + ', '.join(
            'stable' if s else 'unstable' for s in sorted(fit.stable_seen, reverse=True)) + ')')
    if fit.net_seen:
        parts.append('gross/net flag')
    parts.append('overload seen' if fit.overload_seen else 'no overload seen')
    return '; '.join(parts)


def render_text(report: Report) -> list[str]:
    lines = [f'{PROG}: {report.port}, parity {report.parity}, {report.seconds:.1f} s']
    for heard in report.listens:
        if not heard.data:
            lines.append(f'  {heard.baud:6d} baud: nothing arrived in {heard.seconds:.1f} s')
            continue
        best = heard.best
        what = (f'{best.format} ({best.frames} frames)' if best else
                'characters, no supported format' if heard.text >= TEXT_LIKE else
                'framing garbage')
        lines.append(f'  {heard.baud:6d} baud: {len(heard.data)} bytes, '
                     f'{heard.text:.0%} text: {what}')
    heard = report.identified
    if heard is not None:
        lines += _stream_lines(report, heard)
    elif report.modbus:
        lines += _modbus_lines(report)
    else:
        lines += _nothing_lines(report)
    return lines


def _stream_lines(report: Report, heard: Listen) -> list[str]:
    fit = heard.best
    others = best_fit(heard.fits)[1]
    unit = fit.unit or ASSUMED_UNIT
    rate = fit.frames / max(heard.seconds, 1e-3)
    checksum = f', checksum {fit.checksum}' if fit.format == 'ascii_line' else ''
    last = ('overload' if fit.last_value is None else
            f'{fit.last_value:.{fit.decimals or 0}f} {unit} = '
            f'{to_newtons(fit.last_value, unit):.4g} N')
    lines = [f'identified: {fit.format}{checksum} at {heard.baud} baud, parity '
             f'{report.parity}: {fit.consecutive} frames in a row in the template '
             f'{fit.template!r}',
             f'  unit {unit} ({"in the frames" if fit.unit else "assumed: the frames name none"}),'
             f' {fit.decimals} decimals, {rate:.1f} frames/s; {_flags(fit)}',
             f"  last reading {last}; what arrived ends '{printable(heard.data[-48:])}'"]
    if others:
        lines.append('  just as good a fit: ' + ', '.join(o.format for o in others)
                     + ' (the readings so far are ambiguous: change the load and probe again)')
    garbage = [h for h in report.listens if h is not heard and h.data and h.text < TEXT_LIKE]
    if garbage:
        lines.append('  at ' + ', '.join(f'{h.baud} ({h.text:.0%} text)' for h in garbage)
                     + ' baud the same display gives framing garbage')
    if not fit.has_checksum:
        lines.append(f'  {fit.repeats:.0%} of the frames repeat the value before them; '
                     f'{fit.format} has no checksum: if the display sends every reading at '
                     f'least twice also while the load changes, confirm: changes catches '
                     f'flipped bits too')
    return lines + ['', 'tension_node parameters:'] + stream_yaml(report.port, heard, report.parity)


def _modbus_lines(report: Report) -> list[str]:
    lines = []
    for find in report.modbus:
        if find.exception:
            lines.append(f'modbus_rtu: slave {find.slave_id} answers function '
                         f'{find.function} at {find.baud} baud with exception {find.exception}'
                         f' at register {find.register}')
            continue
        layout, why = find.layout
        reading = (f'{layout.value_type} {layout.word_order} = {layout.value:g}' if layout
                   else why)
        lines.append(f'modbus_rtu: slave {find.slave_id}, function {find.function}, '
                     f'registers {find.register}-{find.register + 1} at {find.baud} baud: '
                     f'{find.data.hex(" ")} -> {reading}')
    chosen = report.modbus_value
    if chosen is None:
        return lines + ['a slave answers, but its value layout cannot be told yet '
                        '(see above); tension_node needs modbus_value_type and '
                        'modbus_word_order']
    find, layout = chosen
    if layout.value_type == 'int32':
        lines.append(f'  the register holds the integer {layout.value:g}: set modbus_decimals '
                     f'so that {layout.value:g} / 10^modbus_decimals is what the display shows')
    else:
        lines.append(f'  {layout.value:g} in the display\'s unit (the bus does not say which; '
                     f'{_newtons(layout.value, ASSUMED_UNIT)} N if it is {ASSUMED_UNIT})')
    return lines + ['', 'tension_node parameters:'] + modbus_yaml(report, find, layout)


def _nothing_lines(report: Report) -> list[str]:
    heard = [h for h in report.listens if h.data]
    if not heard:
        listened = ', '.join(str(h.baud) for h in report.listens)
        polled = ', '.join(str(b) for b in report.modbus_bauds)
        ids = report.modbus_ids
        return [f'nothing fits: no byte arrived at {listened} baud, and no Modbus slave '
                f'(ids {ids[0]}-{ids[1]}, functions 3 and 4) answered at {polled} baud: '
                'check power, the cable (TX and RX swapped?), RS-485 A/B, the display\'s '
                'output mode (continuous or command), --parity and --modbus-ids']
    texty = max(heard, key=lambda h: h.text)
    lines = ['nothing fits: no supported format (ascii_line, xk3190_stx, xk3190_eq_reversed,'
             ' xk3190_eq) parses 5 frames in a row of what arrived']
    overloaded = [(h, f) for h in heard for f in h.fits if f.overload_seen]
    if overloaded:
        h, f = overloaded[0]
        lines.append(f'  the display reports overload ({f.format}, checksum {f.checksum}, at '
                     f'{h.baud} baud): unload the cable and probe again')
    if texty.text >= TEXT_LIKE:
        lines.append(f'  at {texty.baud} baud the bytes look like characters '
                     f"({texty.text:.0%} text): '{printable(texty.data, limit=64)}'")
        lines.append('  an unsupported format: docs/devices.md says how to read it; '
                     'tension_node cannot parse it as it is')
    else:
        lines.append('  at no baud rate tried do the bytes look like characters (best: '
                     f'{texty.baud} baud, {texty.text:.0%} text): a stream at another baud '
                     'rate or parity, or a binary protocol' + (
                         '; try without --baud' if len(report.listens) < 3 else ''))
    lines.append(f'  hex at {texty.baud} baud: {_hexdump(texty.data)}')
    return lines


def stream_yaml(port: str, heard: Listen, parity: str) -> list[str]:
    fit = heard.best
    unit = fit.unit or ASSUMED_UNIT
    return [
        '/**/tension_node:',
        '  ros__parameters:',
        '    backend: serial',
        f'    channels: [{names.CABLE_NAMES[0]}]       # add the other display: probe its port',
        f"    ports: ['{port}']",
        f'    baud: {heard.baud}',
        f'    parity: {parity}',
        f'    format: {fit.format}',
        f'    checksum: {fit.checksum}',
        f"    unit: '{unit}'" + ('' if fit.unit else '          # assumed: the frames name none'),
        '    confirm: jumps' + ('' if fit.has_checksum else
                               '         # or changes: see above'),
        '    scale: [1.0]',
        '    offset_n: [0.0]',
    ]


def modbus_yaml(report: Report, find: ModbusFind, layout: Layout) -> list[str]:
    values = [f for f in report.modbus if not f.exception and f.baud == find.baud
              and f.function == find.function and f.layout[0] is not None]
    values = values[:len(names.CABLE_NAMES)]
    channels = ', '.join(names.CABLE_NAMES[:len(values)])
    ones = ', '.join('1.0' for _ in values)
    zeros = ', '.join('0.0' for _ in values)
    lines = [
        '/**/tension_node:',
        '  ros__parameters:',
        '    backend: serial',
        f'    channels: [{channels}]',
        f"    ports: ['{report.port}']",
        f'    baud: {find.baud}',
        f'    parity: {report.parity}',
        '    format: modbus_rtu',
        f"    unit: '{ASSUMED_UNIT}'           # assumed: set what the display shows",
        f'    modbus_slave_ids: [{", ".join(str(f.slave_id) for f in values)}]',
        f'    modbus_registers: [{", ".join(str(f.register) for f in values)}]',
        f'    modbus_function: {find.function}',
        f'    modbus_value_type: {layout.value_type}',
        f'    modbus_word_order: {layout.word_order}',
    ]
    if layout.value_type == 'int32':
        lines.append(f'    # modbus_decimals: ?   the register holds {layout.value:g}: '
                     'set it so the value / 10^decimals is what the display shows')
    return lines + [f'    scale: [{ones}]', f'    offset_n: [{zeros}]']


# ---- main --------------------------------------------------------------------------------

def probe(args: argparse.Namespace) -> Report:
    try:
        port = serial.Serial(args.port, (args.baud or STREAM_BAUDS)[0],
                             parity=PARITIES[args.parity], timeout=0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise UsageError(f'{args.port}: cannot open ({_first_line(exc)})') from None
    start = time.monotonic()
    listens: list[Listen] = []
    modbus: list[ModbusFind] = []
    try:
        for baud in args.baud or STREAM_BAUDS:
            _progress(f'listening at {baud} baud')
            heard = listen(port, baud, args.seconds)
            listens.append(heard)
            if heard.best is not None:
                break
            if not heard.data and not listens[:-1]:
                break                          # silent: a polled display, if any
        polled: list[int] = []
        if not any(h.data for h in listens):
            polled = list(args.baud or MODBUS_BAUDS)
            modbus = poll_modbus(port, polled, args.modbus_ids, start + 18.0)
    except (serial.SerialException, OSError) as exc:
        raise UsageError(f'{args.port}: port lost ({_first_line(exc)})') from None
    finally:
        port.close()
    return Report(args.port, args.parity, listens, modbus, time.monotonic() - start,
                  polled, args.modbus_ids)


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        report = probe(args)
    except UsageError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 1
    result = report.as_json()
    if args.json:
        print(json.dumps(result))
    else:
        print('\n'.join(render_text(report)))
    return 0 if result['format'] is not None else 1


if __name__ == '__main__':
    sys.exit(main())

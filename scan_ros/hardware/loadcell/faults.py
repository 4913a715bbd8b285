"""Byte-level fault injection for the load-cell displays, and the count of wrong readings.

Independent of the parsers by construction: a :class:`Display` makes frames with the
emulator's encoders, a :class:`FaultInjector` damages the byte stream the way a serial
line and a careless bench do (garbage, bursts, truncation, dropped, duplicated or flipped
bits and bytes, a lost unit or digits, a frame cut short and padded, a blank for a
sign), knowing only what any frame of the format is made of (digits, the sign position,
the unit text), and :func:`run_faults` feeds the damaged stream through the very objects
the pyserial sensor uses (parser, :class:`.gate.ReadingGate`, :func:`.gate.frame_force`)
and checks every published reading against what the display sent. A *wrong* reading is
one the display never sent: not within half a count of the frame it came out of or of
the two frames before it. Time is the wire's: bytes at ``baud``, frames back to back.

Used by ``bench/bench_tension_faults.py`` (10^5 frames per kind and format) and by
the tests (fewer frames, the same code).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

from scan_ros.hardware.loadcell.emulator import (
    encode_ascii_line,
    encode_xk3190_eq,
    encode_xk3190_stx,
)
from scan_ros.hardware.loadcell.gate import ReadingGate, WireClock, frame_force
from scan_ros.hardware.loadcell.parsers import (
    Frame,
    FrameError,
    ModbusReplyParser,
    RegisterFormat,
    make_parser,
    with_crc,
)
from scan_ros.hardware.loadcell.units import NEWTONS_PER_UNIT, from_newtons, to_newtons

FAULT_KINDS = ('garbage', 'ascii_noise', 'burst', 'truncation', 'dropped_bytes',
               'duplicated_bytes', 'bit_flips', 'lost_unit', 'lost_digits', 'padded',
               'space_sign', 'mixed')
# kinds that only make sense for text frames
TEXT_ONLY = ('ascii_noise', 'lost_unit', 'lost_digits', 'padded', 'space_sign')
BURST_BYTES = 100_000
MODBUS_SLAVE = 1


@dataclass(frozen=True)
class Display:
    """What one emulated display sends: a format, its style, unit and decimals."""

    name: str
    fmt: str
    unit: str = 'kg'                 # the display's unit
    decimals: int = 3
    style: str = 'status'            # ascii_line: status, a12e, plain
    checksum: bool = False           # ascii_line: XOR at the end of each line
    config_unit: str = 'kg'          # tension_node's `unit` (what a frame without one means)
    register_format: RegisterFormat = field(default_factory=RegisterFormat)

    @property
    def parser_checksum(self) -> str:
        return 'xor_hex' if self.checksum or self.style == 'a12e' else 'none'

    def frame(self, force_n: float) -> tuple[bytes, float]:
        """The frame for ``force_n`` and the force it shows [N] (±inf for overload)."""
        overload = math.isinf(force_n)
        shown = 0.0 if overload else round(from_newtons(force_n, self.unit), self.decimals) + 0.0
        if self.fmt == 'ascii_line':
            data = encode_ascii_line(shown, self.unit, self.decimals, style=self.style,
                                     checksum=self.checksum, overload=overload,
                                     stable=abs(shown) < 50)
        elif self.fmt == 'xk3190_stx':
            data = encode_xk3190_stx(shown, self.decimals)
        elif self.fmt in ('xk3190_eq', 'xk3190_eq_reversed'):
            data = encode_xk3190_eq(shown, self.decimals, self.fmt == 'xk3190_eq_reversed')
        else:
            payload = self.register_format.encode(force_n if overload else shown)
            data = with_crc(bytes((MODBUS_SLAVE, 3, 4)) + payload)
            shown = self.register_format.decode(payload)
        return data, force_n if overload else to_newtons(shown, self.unit)

    @property
    def has_overload_frame(self) -> bool:
        """The XK3190 manuals describe no overload frame for formats 0, 1 and 2."""
        return self.fmt in ('ascii_line', 'modbus_rtu')

    @property
    def count_n(self) -> float:
        """One count of the display [N]."""
        if self.fmt == 'modbus_rtu' and self.register_format.value_type == 'float32':
            return 1e-6
        return NEWTONS_PER_UNIT[self.unit] * 10.0 ** -self.decimals

    @property
    def sign_index(self) -> int:
        """Where the sign of a text frame is (A12E: the first place of the weight field)."""
        if self.fmt == 'ascii_line':
            return {'status': 6, 'plain': 0, 'a12e': 2}[self.style]
        return 8 if self.fmt == 'xk3190_eq_reversed' else 1

    @property
    def has_unit(self) -> bool:
        return self.fmt == 'ascii_line'


DISPLAYS = (
    Display('ascii_status', 'ascii_line', unit='N', decimals=3, style='status',
            config_unit='kg'),
    Display('ascii_plain', 'ascii_line', unit='N', decimals=2, style='plain',
            config_unit='kg'),
    Display('ascii_a12e', 'ascii_line', unit='kg', decimals=3, style='a12e'),
    Display('xk3190_stx', 'xk3190_stx', unit='kg', decimals=3),
    Display('xk3190_eq_reversed', 'xk3190_eq_reversed', unit='kg', decimals=3),
    Display('xk3190_eq', 'xk3190_eq', unit='kg', decimals=2),
    Display('modbus_int32', 'modbus_rtu', unit='kg', decimals=2,
            register_format=RegisterFormat('int32', 'ABCD', 2)),
    Display('modbus_float32', 'modbus_rtu', unit='N', decimals=3, config_unit='N',
            register_format=RegisterFormat('float32', 'CDAB')),
)


def truth_signal(n: int, rng: random.Random, step_n: float = 0.25, repeat: int = 1,
                 overloads: bool = True) -> list[float]:
    """Tensions [N] a bench produces, one per frame: a random walk between -3 and 60 N
    (steps up to ``step_n`` per frame), now and then a real step of 5-25 N (a cable
    slipping, a hand on it) and, with ``overloads``, an overload (inf) for a dozen
    frames. Each value ``repeat`` times (a display whose conversions are slower than its
    frames)."""
    values: list[float] = []
    force = 2.0
    overload_left = 0
    while len(values) < n:
        if overload_left:
            overload_left -= 1
            value = math.inf if overload_left else (force := 30.0)
        else:
            r = rng.random()
            if r < 0.002:
                force += rng.choice((-1, 1)) * rng.uniform(5.0, 25.0)
            elif r < 0.0025 and overloads:
                overload_left = 12
            else:
                force += rng.uniform(-step_n, step_n)
            force = min(60.0, max(-3.0, force))
            value = force
        values.extend([value] * repeat)
    return values[:n]


class FaultInjector:
    """Damages frames of one kind; :meth:`damage` returns the bytes to send instead."""

    def __init__(self, kind: str, display: Display, rng: random.Random,
                 rate: float = 0.1, burst_every: int = 5000,
                 mix: tuple[str, ...] | None = None) -> None:
        if kind not in FAULT_KINDS or any(k not in _DAMAGE for k in mix or ()):
            raise ValueError(f'unknown fault kind {kind!r} / {mix!r}')
        self.kind = kind
        self.mix = mix
        self.display = display
        self.rng = rng
        self.rate = rate
        self.burst_every = burst_every
        self.faulted = 0
        self._text = display.fmt != 'modbus_rtu'
        self._alphabet = b''

    def applies(self) -> bool:
        if self.kind == 'lost_unit':
            return self.display.has_unit
        return self._text or self.kind not in TEXT_ONLY

    def learn_alphabet(self, frames: list[bytes]) -> None:
        """The characters of the display's own frames (for ``ascii_noise``)."""
        self._alphabet = bytes(sorted(set(b''.join(frames)) | set(b'\r\n')))

    def damage(self, index: int, frame: bytes) -> bytes:
        kind = self.kind
        if kind == 'burst':
            if index % self.burst_every != self.burst_every // 2:
                return frame
            self.faulted += 1
            return self.rng.randbytes(BURST_BYTES) + frame
        if self.rng.random() >= self.rate:
            return frame
        if kind == 'mixed':
            kinds = self.mix or [k for k in FAULT_KINDS if k not in ('mixed', 'burst')
                                 and (self._text or k not in TEXT_ONLY)]
            kind = self.rng.choice(kinds)
        damaged = _DAMAGE[kind](self, frame)
        if damaged != frame:
            self.faulted += 1
        return damaged

    # ---- one function per kind -------------------------------------------------------

    def _garbage(self, frame: bytes) -> bytes:
        return self.rng.randbytes(self.rng.randint(1, 64)) + frame

    def _ascii_noise(self, frame: bytes) -> bytes:
        n = self.rng.randint(1, 40)
        return bytes(self.rng.choice(self._alphabet) for _ in range(n)) + frame

    def _truncation(self, frame: bytes) -> bytes:
        return frame[:self.rng.randint(1, len(frame) - 1)]

    def _dropped_bytes(self, frame: bytes) -> bytes:
        data = bytearray(frame)
        for _ in range(min(len(data) - 1, self.rng.randint(1, 3))):
            del data[self.rng.randrange(len(data))]
        return bytes(data)

    def _duplicated_bytes(self, frame: bytes) -> bytes:
        i = self.rng.randrange(len(frame))
        return frame[:i + 1] + frame[i:]

    def _bit_flips(self, frame: bytes) -> bytes:
        data = bytearray(frame)
        data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
        return bytes(data)

    def _lost_unit(self, frame: bytes) -> bytes:
        unit = self.display.unit.encode('ascii')
        i = frame.rfind(unit)
        if not self.display.has_unit or i < 0:
            return frame
        return frame[:i] + frame[i + len(unit):]

    def _lost_digits(self, frame: bytes) -> bytes:
        digits = [i for i, b in enumerate(frame) if 0x30 <= b <= 0x39]
        if self.display.style == 'a12e':      # keep the checksum's hex digits
            digits = [i for i in digits if i < len(frame) - 4]
        if not digits:
            return frame
        lost = set(self.rng.sample(digits, min(len(digits), self.rng.randint(1, 2))))
        return bytes(b for i, b in enumerate(frame) if i not in lost)

    def _padded(self, frame: bytes) -> bytes:
        end = len(frame) - 2 if frame.endswith(b'\r\n') else len(frame)
        if end < 3:
            return frame
        cut = self.rng.randint(1, min(3, end - 2))
        return frame[:end - cut] + b' ' * cut + frame[end:]

    def _space_sign(self, frame: bytes) -> bytes:
        i = self.display.sign_index
        if i >= len(frame) or frame[i] == 0x20:
            return frame
        return frame[:i] + b' ' + frame[i + 1:]


_DAMAGE: dict[str, Callable[[FaultInjector, bytes], bytes]] = {
    'garbage': FaultInjector._garbage,
    'ascii_noise': FaultInjector._ascii_noise,
    'truncation': FaultInjector._truncation,
    'dropped_bytes': FaultInjector._dropped_bytes,
    'duplicated_bytes': FaultInjector._duplicated_bytes,
    'bit_flips': FaultInjector._bit_flips,
    'lost_unit': FaultInjector._lost_unit,
    'lost_digits': FaultInjector._lost_digits,
    'padded': FaultInjector._padded,
    'space_sign': FaultInjector._space_sign,
}


@dataclass
class FaultRun:
    """What one display went through under one fault kind."""

    display: str
    kind: str
    frames: int = 0           # frames the display sent
    faulted: int = 0          # frames damaged (or bursts inserted)
    published: int = 0        # readings that came out
    wrong: int = 0            # readings the display never sent
    malformed: int = 0        # parser: malformed frames and checksum failures
    rejected: int = 0         # gate: frames in a layout the display does not use
    held: int = 0             # gate: jumps that no second frame confirmed
    worst_error_n: float = 0.0
    examples: list[str] = field(default_factory=list)

    @property
    def published_share(self) -> float:
        """Published readings per undamaged frame (how much the checks cost)."""
        clean = self.frames - self.faulted
        return self.published / clean if clean > 0 else 0.0


def run_faults(display: Display, kind: str, frames: int, seed: int = 0, *,
               rate: float = 0.1, baud: int = 9600, max_rate_n_s: float = 50.0,
               template_frames: int = 10, confirm: str = 'jumps',
               repeat: int = 1, burst_every: int = 5000) -> FaultRun:
    """Send ``frames`` frames of ``display`` damaged by ``kind`` through the sensor's
    parser and gate; count what came out and what was wrong."""
    rng = random.Random(seed)
    run = FaultRun(display.name, kind)
    injector = FaultInjector(kind, display, rng, rate, burst_every)
    if not injector.applies():
        return run
    truth = truth_signal(frames, rng, repeat=repeat, overloads=display.has_overload_frame)
    encoded = [display.frame(force) for force in truth]
    injector.learn_alphabet([data for data, _ in encoded[:200]])
    modbus = display.fmt == 'modbus_rtu'
    parser = make_parser(display.fmt, display.parser_checksum, display.register_format)
    gate = ReadingGate(template_frames, max_rate_n_s, confirm)
    char_s = 10.0 / baud
    clock = WireClock(char_s)
    shown: list[float] = []
    now = 0.0
    tolerance = 0.5 * display.count_n
    for index, (data, force_shown) in enumerate(encoded):
        shown.append(force_shown)
        sent = injector.damage(index, data)
        now += len(sent) * char_s
        if modbus:
            now += 0.01                           # the master polls at 100 Hz
            assert isinstance(parser, ModbusReplyParser)
            parser.expect(MODBUS_SLAVE, 3, 2)
        for event in parser.feed(sent):
            if isinstance(event, FrameError):
                gate.interrupt()
                continue
            assert isinstance(event, Frame)
            force, count = frame_force(event, display.config_unit)
            t = now if modbus else clock.stamp(event.size, now)
            if not gate.offer(event, force, t, count):
                continue
            run.published += 1
            candidates = shown[max(0, index - 2):index + 1]
            if not any(_same(force, c, tolerance) for c in candidates):
                run.wrong += 1
                error = min(abs(force - c) for c in candidates)
                run.worst_error_n = max(run.worst_error_n, error)
                if len(run.examples) < 5:
                    run.examples.append(f'{force:.4g} N from {sent[-40:]!r} '
                                        f'(sent {candidates[-1]:.4g} N)')
    run.frames = frames
    run.faulted = injector.faulted
    run.malformed = parser.malformed + parser.checksum_failures
    run.rejected = gate.rejected
    run.held = gate.held
    return run


def _same(a: float, b: float, tolerance: float) -> bool:
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= tolerance


def run_case(case: tuple[Display, str, int, int, dict]) -> FaultRun:
    """:func:`run_faults` on one ``(display, kind, frames, seed, options)`` tuple (for a
    process pool)."""
    display, kind, frames, seed, options = case
    return run_faults(display, kind, frames, seed, **options)

"""Frame parsers for serial force displays: pure byte-stream state machines, no I/O.

Each parser is fed bytes as they arrive (any chunking: single bytes, half frames, many
frames at once) and returns what those bytes completed: :class:`Frame` objects and
:class:`FrameError` objects. It never raises on input and keeps its buffer bounded, so
garbage, truncated frames and floods cost a counter, not a crash. A frame that parses is
not yet a reading: :mod:`.gate` checks it against the template the display has been
sending and against how fast the cable can move. Formats (the indicator families they
come from: docs/devices.md), and what overload looks like:

``ascii_line``
    One reading per CR/LF-terminated line: optional status words (``ST``/``US``/``OL``,
    ``GS``/``NT``, comma-separated as on Selleton/Kern indicators, or glued ``WG``/``WN``
    as on the Yaohua XK3190-A12E), sign, digits with a decimal point, optional unit,
    and with ``checksum='xor_hex'`` two ASCII-hex digits: the XOR of every byte before them.
    ``ST,GS,+  5.12kg``, ``WG004.139kg3D``, ``-0.25 N``. Overload: the status word ``OL``
    with blanks for the number (``OL,GS,+       ``), blanks and ``OL`` in the A12E's
    weight field (``WG     OLkg`` and its checksum), or a line that reads ``OL``.
``xk3190_stx``
    Yaohua XK3190 continuous format 0: STX, sign, 6 digits, number of decimals, XOR of
    the 8 bytes after STX as two ASCII-hex digits, ETX (``\\x02+0015600 19\\x03`` without
    the space = 1560). The manuals describe no overload frame; a frame without six
    digits is malformed.
``xk3190_eq_reversed``
    XK3190 format 1: ``=`` and 8 characters, the display string least significant first,
    the sign (``0`` or ``-``) last, frames back to back with no line end
    (``=000.3000`` = 3.000, ``=00.1000-`` = -1.00). No overload frame is documented.
``xk3190_eq``
    XK3190 format 2: ``=``, sign, the display string most significant first (``=-0001.00``).
    No overload frame is documented.
``modbus_rtu``
    Replies to Modbus RTU reads of a register pair (:class:`ModbusReplyParser`, requests
    from :func:`modbus_read_request`), value int32 scaled by decimals or float32, any word
    order, CRC-16 checked. Overload: a float32 infinity or an int32 at its limits
    (0x7FFFFFFF, 0x80000000); a float32 NaN is malformed.
"""

from __future__ import annotations

import abc
import math
import re
import struct
from dataclasses import dataclass, field

from scan_ros.hardware.loadcell.units import canonical_unit

MALFORMED = 'malformed'
CHECKSUM = 'checksum'

FORMATS = ('ascii_line', 'xk3190_stx', 'xk3190_eq_reversed', 'xk3190_eq', 'modbus_rtu')
CONTINUOUS_FORMATS = FORMATS[:4]
CHECKSUMS = ('none', 'xor_hex')
VALUE_TYPES = ('int32', 'float32')
WORD_ORDERS = ('ABCD', 'CDAB', 'BADC', 'DCBA')


@dataclass(frozen=True, slots=True)
class Frame:
    """One reading as the display sent it (display units; see :mod:`.units`).

    ``value`` is ±inf when the display reports overload (the sign where it gives one).
    ``unit`` is the unit named in the frame (canonical), None when the frame names none.
    ``shape`` is the frame's template (see :mod:`.gate`): the layout with the digits and
    the number's blank padding replaced by ``9`` and an explicit sign by ``s``; frames of
    one display share it as long as the display's settings do not change. ``decimals``
    is the number of digits after the point (None where the format has no such thing),
    ``size`` the frame's length in bytes. The last three do not take part in ``==``.
    """

    value: float
    unit: str | None = None
    stable: bool | None = None
    net: bool | None = None
    overload: bool = False
    shape: str = field(default='', compare=False)
    decimals: int | None = field(default=None, compare=False)
    size: int = field(default=0, compare=False)


@dataclass(frozen=True, slots=True)
class FrameError:
    """Bytes that did not make a reading; ``kind`` is MALFORMED or CHECKSUM."""

    kind: str
    message: str


Event = Frame | FrameError


def xor_checksum(data: bytes) -> int:
    """XOR of all bytes (the XK3190 / A12E checksum)."""
    value = 0
    for byte in data:
        value ^= byte
    return value


def _hex_byte(field: bytes) -> int | None:
    """Two ASCII-hex digits as an int, None if they are not hex."""
    if len(field) != 2:
        return None
    try:
        return int(field, 16)
    except ValueError:
        return None


def _printable(data: bytes, limit: int = 24) -> str:
    """Bytes for a one-line message: printable ASCII kept, the rest as \\xNN."""
    text = data[:limit].decode('ascii', 'backslashreplace')
    text = ''.join(c if c.isprintable() else f'\\x{ord(c):02x}' for c in text)
    return repr(text + ('...' if len(data) > limit else ''))


class FrameParser(abc.ABC):
    """Incremental parser; counts ``frames``, ``malformed`` and ``checksum_failures``."""

    def __init__(self) -> None:
        self.frames = 0
        self.malformed = 0
        self.checksum_failures = 0

    @abc.abstractmethod
    def feed(self, data: bytes) -> list[Event]:
        """Parse ``data`` (appended to any incomplete frame) and return what it completed."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget any incomplete frame (after a reconnect or a timeout)."""

    def _bad(self, message: str) -> FrameError:
        self.malformed += 1
        return FrameError(MALFORMED, message)

    def _bad_checksum(self, message: str) -> FrameError:
        self.checksum_failures += 1
        return FrameError(CHECKSUM, message)


# ---------------------------------------------------------------------------------------
# ascii_line

_LINE = re.compile(
    r'(?P<status>(?:\s*[A-Za-z]{1,2}\s*,)*)'      # ST, GS,  (Selleton / Kern)
    r'(?P<prefix>\s*?[A-Za-z]{0,2}?)'             # WG, wn   (Yaohua A12E)
    r'(?P<field>\s*(?P<sign>[+-])?\s*(?P<num>\d+\.?\d*|\.\d+))'
    r'(?P<gap>\s*)(?P<unit>[A-Za-z]{1,3})?(?P<tail>\s*)$')
# an overload line: status words and/or a prefix, maybe a sign, blanks, OL, maybe the unit
_OVERLOAD_LINE = re.compile(
    r'(?P<status>(?:\s*[A-Za-z]{1,2}\s*,)*)(?P<prefix>\s*?[A-Za-z]{0,2}?)'
    r'\s*(?P<sign>[+-])?\s*(?P<ol>OL)?\s*(?P<unit>[A-Za-z]{1,3})?\s*$')

# status word -> (stable, net); None = says nothing about it
_STATUS_WORDS: dict[str, tuple[bool | None, bool | None]] = {
    'ST': (True, None), 'US': (False, None), 'OL': (False, None),
    'GS': (None, False), 'NT': (None, True), 'G': (None, False), 'N': (None, True),
    'WG': (None, False), 'WN': (None, True), 'W': (None, None),
}

# template masks (see Frame.shape): the number field keeps only its layout
_FIELD_MASK = str.maketrans('0123456789 \t+-', '999999999999ss')
_HEAD_MASK = str.maketrans('ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz', 'A' * 52)


def _decimals(num: str) -> int:
    """Digits after the decimal point of a number as sent."""
    point = num.find('.')
    return 0 if point < 0 else len(num) - point - 1


class AsciiLineParser(FrameParser):
    """``ascii_line``: one reading per CR- or LF-terminated line (see the module docstring)."""

    def __init__(self, checksum: str = 'none', max_line: int = 128) -> None:
        super().__init__()
        if checksum not in CHECKSUMS:
            raise ValueError(f'unknown checksum {checksum!r} (one of {", ".join(CHECKSUMS)})')
        self._xor = checksum == 'xor_hex'
        self._max_line = max_line
        self._buf = b''
        self._discarding = False   # inside a line that already overflowed
        self._status_cache: dict[str, tuple[bool | None, bool | None] | str] = {}

    def reset(self) -> None:
        self._buf = b''
        self._discarding = False

    def feed(self, data: bytes) -> list[Event]:
        if not data:
            return []
        text = self._buf + data
        if b'\r' in text:
            text = text.replace(b'\r', b'\n')
        lines = text.split(b'\n')
        self._buf = lines.pop()
        out: list[Event] = []
        if lines and self._discarding:
            lines[0] = b''       # the end of a line already reported as too long
            self._discarding = False
        for line in lines:
            if line:
                out.append(self._parse(line))
        if len(self._buf) > self._max_line:
            if not self._discarding:
                out.append(self._bad(f'line longer than {self._max_line} bytes'))
            self._discarding = True
            self._buf = b''
        return out

    def _parse(self, raw: bytes) -> Event:
        if self._xor:
            if len(raw) < 3:
                return self._bad(f'line too short for a checksum: {_printable(raw)}')
            expected = _hex_byte(raw[-2:])
            if expected is None:
                return self._bad(f'checksum field is not hex: {_printable(raw)}')
            raw = raw[:-2]
            actual = xor_checksum(raw)
            if actual != expected:
                return self._bad_checksum(
                    f'XOR checksum {actual:02X} != {expected:02X} in {_printable(raw)}')
        try:
            text = raw.decode('ascii')
        except UnicodeDecodeError:
            return self._bad(f'non-ASCII bytes in line {_printable(raw)}')
        if 'OL' in text:
            overload = self._overload(text, raw)
            if overload is not None:
                return overload
        match = _LINE.match(text)
        if match is None:
            return self._bad(f'not a reading: {_printable(raw)}')
        status, prefix, field_text, sign, num, gap, unit_text, tail = match.groups()
        flags = self._status(status + prefix)
        if isinstance(flags, str):
            return self._bad(f'{flags} in {_printable(raw)}')
        unit = None
        if unit_text is not None:
            unit = canonical_unit(unit_text)
            if unit is None:
                return self._bad(f'unknown unit {unit_text!r} in {_printable(raw)}')
        if 'OL' in status.upper():            # the display says overload, whatever it shows
            self.frames += 1
            return Frame(-math.inf if sign == '-' else math.inf, unit, False, flags[1], True,
                         '', None, len(raw) + 1)
        value = float(num)
        if sign == '-':
            value = -value
        shape = ((status + prefix).translate(_HEAD_MASK) + field_text.translate(_FIELD_MASK)
                 + gap + (unit_text or '') + tail)
        self.frames += 1
        return Frame(value, unit, flags[0], flags[1], False, shape, _decimals(num),
                     len(raw) + 1)

    def _overload(self, text: str, raw: bytes) -> Frame | FrameError | None:
        """An overload line (``OL,GS,+``, ``WG     OLkg``, ``OL``), an error for a line that
        says OL but is malformed otherwise, None for a line that is no overload line."""
        match = _OVERLOAD_LINE.match(text)
        if match is None:
            return None
        status, prefix, sign, ol, unit_text = match.groups()
        words = [w.strip().upper() for w in (status + prefix).split(',') if w.strip()]
        if ol is None and 'OL' not in words:
            return None
        flags = self._status(status + prefix)
        if isinstance(flags, str):
            return self._bad(f'{flags} in {_printable(raw)}')
        unit = None
        if unit_text is not None:
            unit = canonical_unit(unit_text)
            if unit is None:
                return self._bad(f'unknown unit {unit_text!r} in {_printable(raw)}')
        self.frames += 1
        return Frame(-math.inf if sign == '-' else math.inf, unit, False, flags[1], True,
                     '', None, len(raw) + 1)

    def _status(self, words: str) -> tuple[bool | None, bool | None] | str:
        """Stable and net flags from the status words, or an error text (cached)."""
        cached = self._status_cache.get(words)
        if cached is not None:
            return cached
        stable = net = None
        result: tuple[bool | None, bool | None] | str
        for word in (w.strip().upper() for w in words.split(',')):
            if not word:
                continue
            flags = _STATUS_WORDS.get(word)
            if flags is None:
                result = f'unknown status word {word!r}'
                break
            stable = flags[0] if flags[0] is not None else stable
            net = flags[1] if flags[1] is not None else net
        else:
            result = (stable, net)
        if len(self._status_cache) < 64:
            self._status_cache[words] = result
        return result


# ---------------------------------------------------------------------------------------
# fixed-length frames with a start byte

_STX_SIGN = {b'+': 's', b'-': 's', b' ': ' '}
_FOLLOWERS = {b'=': frozenset(b'= \t\r\n')}
# the display string of an '=' frame, most significant first: right-aligned digits with
# at most one point, blank-padded on the left only (frames cut short and padded are not)
_EQ_SHOWN = re.compile(rb' *(?:\d+\.?\d*|\.\d+)')


class _StartByteParser(FrameParser):
    """Frames of ``length`` bytes beginning with ``start``; stray bytes between them are
    reported once per run, whitespace between frames is ignored.

    With ``needs_follower`` (formats without an end byte) a frame is only taken once the
    byte after it shows that it ended there: the next start byte or whitespace. A frame
    with a byte too many (a duplicated digit) would otherwise parse, shifted by one.
    """

    start = b''
    length = 0
    needs_follower = False

    def __init__(self) -> None:
        super().__init__()
        self._buf = b''
        self._skipping = False   # the current run of stray bytes was reported already

    def reset(self) -> None:
        self._buf = b''
        self._skipping = False

    def _stray(self, junk: bytes, out: list[Event]) -> None:
        if junk.strip() and not self._skipping:
            out.append(self._bad(f'bytes outside a frame: {_printable(junk.strip())}'))
            self._skipping = True

    def feed(self, data: bytes) -> list[Event]:
        buf = self._buf + data
        out: list[Event] = []
        i = 0
        n = len(buf)
        start, length = self.start, self.length
        while True:
            j = buf.find(start, i)
            if j < 0:
                self._stray(buf[i:], out)
                self._buf = b''
                return out
            if j > i:
                self._stray(buf[i:j], out)
            if n - j < length + self.needs_follower:
                self._buf = buf[j:]
                return out
            frame = buf[j:j + length]
            restart = frame.find(start, 1)
            if restart > 0:
                out.append(self._bad(f'truncated frame {_printable(frame[:restart])}'))
                self._skipping = False
                i = j + restart
                continue
            if self.needs_follower and buf[j + length] not in _FOLLOWERS[start]:
                out.append(self._bad(f'frame {_printable(frame)} is followed by '
                                     f'{_printable(buf[j + length:j + length + 1])}, '
                                     f'not by the next frame'))
                self._skipping = True         # the stray bytes belong to this report
                i = j + length
                continue
            event = self._parse(frame)
            self._skipping = isinstance(event, FrameError)
            out.append(event)
            i = j + length

    @abc.abstractmethod
    def _parse(self, frame: bytes) -> Event:
        """A whole frame, start byte included."""


class Xk3190StxParser(_StartByteParser):
    """``xk3190_stx``: STX sign d d d d d d decimals xor-hi xor-lo ETX (12 bytes)."""

    start = b'\x02'
    length = 12

    def _parse(self, frame: bytes) -> Event:
        if frame[11] != 0x03:
            return self._bad(f'frame does not end with ETX: {_printable(frame)}')
        sign, digits, decimals = frame[1:2], frame[2:8], frame[8:9]
        expected = _hex_byte(frame[9:11])
        if sign not in (b'+', b'-', b' ') or not digits.isdigit() \
                or decimals not in (b'0', b'1', b'2', b'3', b'4') or expected is None:
            return self._bad(f'bad XK3190 format-0 frame {_printable(frame)}')
        actual = xor_checksum(frame[1:9])
        if actual != expected:
            return self._bad_checksum(
                f'XOR checksum {actual:02X} != {expected:02X} in {_printable(frame)}')
        places = decimals[0] - 0x30
        value = int(digits) / 10 ** places
        self.frames += 1
        return Frame(-value if sign == b'-' else value, shape=f'{_STX_SIGN[sign]}{places}',
                     decimals=places, size=len(frame))


class Xk3190EqualsParser(_StartByteParser):
    """``xk3190_eq_reversed`` (format 1, ``reversed_digits=True``) and ``xk3190_eq``
    (format 2): ``=`` and 8 characters, frames back to back; a frame is complete when
    the next one starts (or a line end follows)."""

    start = b'='
    length = 9
    needs_follower = True

    def __init__(self, reversed_digits: bool) -> None:
        super().__init__()
        self._reversed = reversed_digits

    def _parse(self, frame: bytes) -> Event:
        payload = frame[1:]
        if self._reversed:
            sign, shown = payload[-1:], payload[-2::-1]
        else:
            sign, shown = payload[:1], payload[1:]
        # the sign is '0' (or '+') or '-': a blank there is a damaged frame, not a plus
        if sign not in (b'0', b'+', b'-') or _EQ_SHOWN.fullmatch(shown) is None:
            return self._bad(f'bad XK3190 "=" frame {_printable(frame)}')
        text = shown.decode('ascii')
        value = float(text)
        self.frames += 1
        return Frame(-value if sign == b'-' else value,
                     shape='s' + text.translate(_FIELD_MASK), decimals=_decimals(text),
                     size=len(frame))


# ---------------------------------------------------------------------------------------
# Modbus RTU

def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def modbus_crc16(data: bytes) -> int:
    """Modbus CRC-16 (init 0xFFFF, reflected polynomial 0xA001); sent low byte first."""
    crc = 0xFFFF
    for byte in data:
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ byte) & 0xFF]
    return crc


def with_crc(data: bytes) -> bytes:
    """``data`` followed by its Modbus CRC, low byte first."""
    return data + struct.pack('<H', modbus_crc16(data))


def modbus_read_request(slave_id: int, function: int, register: int, count: int = 2) -> bytes:
    """A read-holding (3) or read-input (4) registers request: 8 bytes with CRC."""
    if not 1 <= slave_id <= 247:
        raise ValueError(f'Modbus slave id {slave_id} is outside 1..247')
    if function not in (3, 4):
        raise ValueError(f'Modbus function {function} is not 3 or 4')
    if not 0 <= register <= 0xFFFF or not 1 <= count <= 125:
        raise ValueError(f'bad Modbus register range {register} + {count}')
    return with_crc(struct.pack('>BBHH', slave_id, function, register, count))


_EXCEPTIONS = {1: 'illegal function', 2: 'illegal data address', 3: 'illegal data value',
               4: 'slave device failure', 6: 'slave device busy'}


INT32_MIN, INT32_MAX = -2 ** 31, 2 ** 31 - 1


def reorder_words(data: bytes, order: str) -> bytes:
    """Four register bytes in wire ``order`` <-> ABCD (each order is its own inverse)."""
    if order == 'ABCD':
        return data
    if order == 'CDAB':
        return data[2:4] + data[0:2]
    if order == 'BADC':
        return bytes((data[1], data[0], data[3], data[2]))
    return data[::-1]


@dataclass(frozen=True)
class RegisterFormat:
    """How a value sits in a register pair: int32 scaled by ``decimals`` or float32,
    in word/byte order ``ABCD`` (high word first), ``CDAB``, ``BADC`` or ``DCBA``."""

    value_type: str = 'int32'
    word_order: str = 'ABCD'
    decimals: int = 2

    def __post_init__(self) -> None:
        if self.value_type not in VALUE_TYPES:
            raise ValueError(f'unknown Modbus value type {self.value_type!r}')
        if self.word_order not in WORD_ORDERS:
            raise ValueError(f'unknown Modbus word order {self.word_order!r}')

    def _reorder(self, data: bytes) -> bytes:
        return reorder_words(data, self.word_order)

    def decode(self, data: bytes) -> float:
        """The value in four register bytes as they came off the wire.

        Overload reads ±inf: a float32 infinity, or an int32 at its limits (a display
        cannot show those, it saturates there). A float32 NaN comes back as NaN.
        """
        abcd = self._reorder(data)
        if self.value_type == 'float32':
            return struct.unpack('>f', abcd)[0]
        raw = struct.unpack('>i', abcd)[0]
        if raw in (INT32_MIN, INT32_MAX):
            return math.copysign(math.inf, raw)
        return raw / 10 ** self.decimals

    def encode(self, value: float) -> bytes:
        """Four register bytes in wire order (int32 saturates at its range)."""
        if self.value_type == 'float32':
            abcd = struct.pack('>f', value)
        else:
            scaled = value * 10 ** self.decimals
            raw = round(scaled) if math.isfinite(scaled) else (1 if scaled > 0 else -1) * 2 ** 31
            abcd = struct.pack('>i', max(INT32_MIN, min(INT32_MAX, raw)))
        return self._reorder(abcd)


class ModbusReplyParser(FrameParser):
    """The reply to one outstanding read request (a Modbus master waits for one at a time).

    :meth:`expect` announces the request just sent; :meth:`feed` returns the decoded
    :class:`Frame` or a :class:`FrameError` (exception reply, wrong length, bad CRC) once
    the reply is complete. Bytes after that, or with nothing expected, are reported as stray.
    """

    def __init__(self, register_format: RegisterFormat, max_buffer: int = 256) -> None:
        super().__init__()
        self.format = register_format
        self._max = max_buffer
        self._buf = b''
        self._expect: tuple[int, int, int] | None = None
        self._echo = b''
        self._stray_reported = False
        self.replies = 0          # replies with a valid CRC: values and exceptions
        self.last_reply = b''     # the last of them, as it came
    @property
    def waiting(self) -> bool:
        """A request is outstanding and its reply not complete."""
        return self._expect is not None

    def expect(self, slave_id: int, function: int, count: int = 2,
               request: bytes = b'') -> None:
        """The request just sent: drop any old input and wait for its reply.

        ``request``, when given, is skipped if the adapter echoes it back (two-wire RS-485
        adapters with local echo do).
        """
        self._buf = b''
        self._expect = (slave_id, function, count)
        self._echo = request
        self._stray_reported = False

    def reset(self) -> None:
        self._buf = b''
        self._expect = None
        self._stray_reported = False

    def _stray(self, junk: bytes) -> list[Event]:
        if self._stray_reported:
            return []
        self._stray_reported = True
        return [self._bad(f'unexpected bytes on the bus: {_printable(junk)}')]

    def feed(self, data: bytes) -> list[Event]:
        if not data:
            return []
        if self._expect is None:
            return self._stray(data)
        out: list[Event] = []
        buf = self._buf + data
        if self._echo:
            n = min(len(buf), len(self._echo))
            if buf[:n] != self._echo[:n]:
                self._echo = b''
            elif n < len(self._echo):
                self._buf = buf
                return out
            else:
                buf, self._echo = buf[n:], b''
        if not buf:
            self._buf = b''
            return out
        slave, function, count = self._expect
        start = buf.find(bytes((slave,)))
        if start < 0:
            self._buf = b''
            return out + self._stray(buf)
        if start > 0:
            out += self._stray(buf[:start])
            buf = buf[start:]
        if len(buf) > self._max:
            self.reset()
            return out + [self._bad(f'reply from slave {slave} longer than {self._max} bytes')]
        if len(buf) < 3:
            self._buf = buf
            return out
        got = buf[1]
        if got == function:
            total = 5 + buf[2]
            if buf[2] != 2 * count:
                self.reset()
                return out + [self._bad(f'slave {slave} sent {buf[2]} data bytes, '
                                        f'expected {2 * count}')]
        elif got == function | 0x80:
            total = 5
        else:
            self.reset()
            return out + [self._bad(f'slave {slave} answered function {got}, '
                                    f'expected {function}')]
        if len(buf) < total:
            self._buf = buf
            return out
        frame, rest = buf[:total], buf[total:]
        self.reset()
        crc = frame[-2] | frame[-1] << 8
        if modbus_crc16(frame[:-2]) != crc:
            out.append(self._bad_checksum(f'CRC error in reply from slave {slave}'))
            return out + (self._stray(rest) if rest else [])
        self.replies += 1
        self.last_reply = frame
        if got != function:
            code = frame[2]
            out.append(self._bad(f'slave {slave} exception {code} '
                                 f'({_EXCEPTIONS.get(code, "unknown")})'))
        else:
            out.append(self._value(frame))
        if rest:
            out += self._stray(rest)
        return out

    def _value(self, frame: bytes) -> Event:
        value = self.format.decode(frame[3:7])
        if math.isnan(value):
            return self._bad(f'slave {frame[0]} sent NaN (no valid reading)')
        self.frames += 1
        int32 = self.format.value_type == 'int32'
        return Frame(value, overload=math.isinf(value), shape=self.format.value_type,
                     decimals=self.format.decimals if int32 else None, size=len(frame))


def make_parser(fmt: str, checksum: str = 'none',
                register_format: RegisterFormat | None = None) -> FrameParser:
    """The parser for a format name in :data:`FORMATS`."""
    if fmt == 'ascii_line':
        return AsciiLineParser(checksum)
    if fmt == 'xk3190_stx':
        return Xk3190StxParser()
    if fmt == 'xk3190_eq_reversed':
        return Xk3190EqualsParser(reversed_digits=True)
    if fmt == 'xk3190_eq':
        return Xk3190EqualsParser(reversed_digits=False)
    if fmt == 'modbus_rtu':
        return ModbusReplyParser(register_format or RegisterFormat())
    raise ValueError(f'unknown load-cell format {fmt!r} (one of {", ".join(FORMATS)})')

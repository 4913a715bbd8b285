"""Why a load-cell port gives no readings: the likely bench mistake, in one line.

:class:`LinkWindow` counts what one port did over a window of time (bytes, frames,
readings); :func:`link_problem` turns a window without a single reading into the likely
cause: a wrong baud rate (bytes that are not text), a wrong ``format`` (text that does
not parse), ``modbus_rtu`` on a streaming display, a silent port. It is a pure function
of the counts, so each rule has its own test.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# bytes a display's frames are made of: printable ASCII, CR, LF, TAB, STX, ETX
_TEXT_BYTES = frozenset(range(0x20, 0x7F)) | {0x09, 0x0A, 0x0D, 0x02, 0x03}
SAMPLE_BYTES = 32
_ESCAPES = {'\r': '\\r', '\n': '\\n', '\t': '\\t'}


def text_fraction(data: bytes) -> float:
    """The share of ``data`` that could be characters of a display's frames."""
    if not data:
        return 0.0
    return sum(1 for b in data if b in _TEXT_BYTES) / len(data)


def printable(data: bytes, limit: int = SAMPLE_BYTES) -> str:
    """Bytes for a one-line message: printable ASCII kept, the rest as \\xNN."""
    text = data[-limit:].decode('ascii', 'backslashreplace')
    return ''.join(c if c.isprintable() else _ESCAPES.get(c, f'\\x{ord(c):02x}') for c in text)


@dataclass
class LinkWindow:
    """What one port did since the window started."""

    bytes_in: int = 0
    text_bytes: int = 0
    frames: int = 0           # frames that parsed
    readings: int = 0         # readings published
    replies: int = 0          # Modbus: replies with a valid CRC (values or exceptions)
    requests: int = 0         # Modbus: requests sent
    sample: bytes = field(default=b'', repr=False)    # the last bytes that arrived

    def add_bytes(self, data: bytes) -> None:
        self.bytes_in += len(data)
        self.text_bytes += sum(1 for b in data if b in _TEXT_BYTES)
        self.sample = (self.sample + data)[-SAMPLE_BYTES:]


@dataclass(frozen=True)
class Problem:
    """``kind`` is stable while the cause is (log once per kind); ``message`` is one line."""

    kind: str
    message: str


def link_problem(fmt: str, port: str, window: LinkWindow, seconds: float,
                 layout_reason: str = '', learning_frames: int = 0) -> Problem | None:
    """The likely cause of a window without readings on ``port``, None if there were any.

    ``learning_frames``: frames a new layout needs before it is trusted; a window with no
    more frames than that is no problem yet.
    """
    if window.readings:
        return None
    hint = 'try tension_probe --port ' + port
    if fmt == 'modbus_rtu':
        if window.replies:
            return None               # a slave answers: its own errors say the rest
        if window.bytes_in:
            return Problem('modbus_noise', (
                f'{port}: bytes arriving, none parse as modbus_rtu replies: a streaming '
                f'display (another format) or the wrong baud/parity? ({hint})'))
        if window.requests:
            return Problem('modbus_silent', (
                f'{port}: no reply to {window.requests} requests in {seconds:g} s: check '
                f'modbus_slave_ids, baud, parity and the RS-485 A/B wiring ({hint})'))
        return None
    if not window.bytes_in:
        return Problem('silent', (
            f'{port}: no bytes for {seconds:g} s: display off, not streaming, or polled '
            f'(format modbus_rtu)? ({hint})'))
    if not window.frames:
        if window.text_bytes >= 0.9 * window.bytes_in:
            return Problem('text_no_format', (
                f'{port}: bytes arriving, none parse as {fmt}: wrong format or baud? '
                f"They are text ('{printable(window.sample)}'), so likely the format; {hint}"))
        return Problem('garbage', (
            f'{port}: bytes arriving, none parse as {fmt}: wrong format or baud? They are '
            f'not text, so likely the baud rate (or parity); {hint}'))
    if window.frames <= learning_frames:
        return None
    return Problem('layout', (
        f'{port}: frames parse as {fmt} but none is published: '
        f'{layout_reason or "they do not keep one layout"}'))

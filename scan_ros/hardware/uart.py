"""What a UART at one baud rate receives from a sender at another (for the emulators).

A pseudo-terminal moves bytes whatever baud rate either side set, so an emulator on a pty
would answer a driver at any rate. A real serial line does not: a receiver samples the line
at its own bit rate, and bytes sent at another rate arrive as different bytes, framing
errors or nothing. :func:`reframe` models that at the bit level (8N1: a start bit, eight
data bits LSB first, a stop bit; the line idles high): the receiver waits for the line to
be low, checks the start bit half a bit later, samples each data bit in its middle and
drops a byte whose stop bit is low (a framing error), after which it waits for the line to
go high again before it looks for the next start bit. Rates within a UART's tolerance (a
few per cent, e.g. 57 600 against the MX-28's 57 142) pass every byte unchanged.

The driver's rate is read from the pty itself (:func:`line_baud`): on Linux the master side
sees the termios settings the driver gave the slave.

:class:`UartLine` is the same receiver on a continuous time line, for a display that
streams: characters are put on the line as they are sent (with parity and stop bits as
configured) and taken off as the receiver completes them, so an emulator thread delivers
them as time passes. It keeps a character whose stop bit samples low (as the Linux serial
driver does with pyserial's settings, INPCK off) where :func:`reframe` drops it (as some
USB adapters do): both are what a bench can see.
"""

from __future__ import annotations

import array
import bisect
import fcntl
import math
import termios

_TCGETS2 = getattr(termios, 'TCGETS2', 0x802C542A)   # _IOR('T', 0x2A, struct termios2)
_SPEED_WORDS = (9, 10)      # c_ispeed, c_ospeed: 32-bit words 9 and 10 of struct termios2
_BITS_PER_FRAME = 10
_SAME_RATE = 1e-9           # relative difference below which two rates are one


def line_baud(fd: int) -> float | None:
    """The baud rate the other end of pty ``fd`` configured, or None if it cannot be read."""
    try:
        buf = array.array('I', [0] * 16)
        fcntl.ioctl(fd, _TCGETS2, buf)
        rate = buf[_SPEED_WORDS[1]] or buf[_SPEED_WORDS[0]]
        return float(rate) if rate else None
    except (OSError, ValueError):
        return None


def _bits(data: bytes) -> list[int]:
    out = []
    for byte in data:
        out.append(0)
        out.extend((byte >> k) & 1 for k in range(8))
        out.append(1)
    return out


def reframe(data: bytes, sent_baud: float, line_rate: float) -> bytes:
    """The bytes a receiver at ``line_rate`` bit/s gets from ``data`` sent back to back at
    ``sent_baud`` (both 8N1), framing errors dropped."""
    if not data or abs(sent_baud - line_rate) <= _SAME_RATE * sent_baud:
        return bytes(data)
    bits = _bits(data)
    n = len(bits)
    bit_s, sample_s = 1.0 / sent_baud, 1.0 / line_rate
    end_s = n * bit_s

    def level(t: float) -> int:
        i = math.floor(t * sent_baud)
        return bits[i] if 0 <= i < n else 1

    out = bytearray()
    t = 0.0
    while t < end_s:
        if level(t):                       # idle: wait for the next high-to-low edge
            i = math.floor(t * sent_baud) + 1
            while i < n and not (bits[i] == 0 and bits[i - 1] == 1):
                i += 1
            if i >= n:
                break
            t = i * bit_s
        if level(t + 0.5 * sample_s):      # a glitch, not a start bit
            t += 0.5 * sample_s
            continue
        value = 0
        for k in range(8):
            value |= level(t + (1.5 + k) * sample_s) << k
        stop_at = t + (_BITS_PER_FRAME - 0.5) * sample_s
        t = stop_at
        if level(stop_at):
            out.append(value)
            continue
        i = math.floor(stop_at * sent_baud) + 1   # framing error: wait for the line to rise
        while i < n and bits[i] == 0:
            i += 1
        t = max(t, i * bit_s)
    return bytes(out)


# ---- a continuous line ------------------------------------------------------------------

PARITY_BITS = {'none': 0, 'even': 1, 'odd': 1}


def char_bits(byte: int, parity: str = 'none', stop_bits: int = 1) -> tuple[int, ...]:
    """The levels of one character on the wire, start bit first."""
    data = tuple((byte >> i) & 1 for i in range(8))
    bits = (0,) + data
    if parity == 'even':
        bits += (sum(data) & 1,)
    elif parity == 'odd':
        bits += (1 - (sum(data) & 1),)
    return bits + (1,) * stop_bits


class UartLine:
    """One direction of a serial line from a sender at ``tx_baud`` to a receiver at any rate."""

    def __init__(self, tx_baud: float, parity: str = 'none', stop_bits: int = 1) -> None:
        if parity not in PARITY_BITS:
            raise ValueError(f'unknown parity {parity!r}')
        self.tx_baud = float(tx_baud)
        self.parity = parity
        self.stop_bits = stop_bits
        self._bit_s = 1.0 / self.tx_baud
        self.char_s = (1 + 8 + PARITY_BITS[parity] + stop_bits) * self._bit_s
        self._starts: list[float] = []          # start time of each character on the line
        self._bits: list[tuple[int, ...]] = []
        self.free_at_s = 0.0                    # when the line is free for the next character
        self._search_s = 0.0                    # receiver: look for a start bit from here

    @property
    def busy(self) -> bool:
        """Characters are on the line that the receiver has not finished with."""
        return self._search_s < self.free_at_s and bool(self._starts)

    def send(self, data: bytes, at_s: float) -> float:
        """Put ``data`` on the line from ``at_s`` on (or when the line is free); returns
        when its last stop bit has left."""
        t = max(at_s, self.free_at_s)
        for byte in data:
            self._starts.append(t)
            self._bits.append(char_bits(byte, self.parity, self.stop_bits))
            t += self.char_s
        self.free_at_s = t
        return t

    def occupy(self, n_chars: int, at_s: float) -> float:
        """Characters that take their time on the line but are not resampled (sender and
        receiver agree); returns when they have left."""
        self.free_at_s = max(at_s, self.free_at_s) + n_chars * self.char_s
        return self.free_at_s

    def level(self, t: float) -> int:
        """The line's level at ``t`` (1 = idle/mark)."""
        i = bisect.bisect_right(self._starts, t) - 1
        if i < 0:
            return 1
        k = int((t - self._starts[i]) / self._bit_s)
        bits = self._bits[i]
        return bits[k] if k < len(bits) else 1

    def _falling_edge(self, after: float) -> float | None:
        """The first 1 -> 0 transition at or after ``after``, None if none is on the line."""
        i = max(0, bisect.bisect_right(self._starts, after) - 1)
        for j in range(i, len(self._starts)):
            start, bits = self._starts[j], self._bits[j]
            previous = 1                      # idle or the last stop bit before a start bit
            for k, bit in enumerate(bits):
                t = start + k * self._bit_s
                if bit == 0 and previous == 1 and t >= after - 1e-12:
                    return t
                previous = bit
        return None

    def receive(self, rx_baud: float, until_s: float, rx_parity: str = 'none',
                rx_stop_bits: int = 1) -> bytes:
        """The characters a receiver at ``rx_baud`` has completed by ``until_s``.

        The line up to ``until_s`` must be final (nothing sent later starts before it).
        """
        bit = 1.0 / rx_baud
        samples = 1 + 8 + PARITY_BITS[rx_parity]       # start, data, parity: then stop
        out = bytearray()
        while True:
            edge = self._falling_edge(self._search_s)
            if edge is None:                  # nothing more on the line
                self._search_s = max(self._search_s, until_s)
                break
            stop_at = edge + (samples + 0.5) * bit
            if stop_at > until_s:
                self._search_s = edge
                break
            if self.level(edge + 0.5 * bit) != 0:        # a glitch, not a start bit
                self._search_s = edge + 0.5 * bit
                continue
            value = 0
            for i in range(8):
                value |= self.level(edge + (1.5 + i) * bit) << i
            out.append(value)
            self._search_s = stop_at
        self._forget(self._search_s)
        return bytes(out)

    def _forget(self, before: float) -> None:
        """Drop characters that ended before ``before`` (keep the list short)."""
        n = 0
        while n < len(self._starts) and self._starts[n] + len(self._bits[n]) * self._bit_s \
                < before - 2 * self.char_s:
            n += 1
        if n:
            del self._starts[:n]
            del self._bits[:n]

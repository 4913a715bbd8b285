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
"""

from __future__ import annotations

import array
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

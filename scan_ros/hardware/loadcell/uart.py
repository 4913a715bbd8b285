"""A serial line at the bit level: what a receiver at one baud rate makes of a sender at another.

A pseudo-terminal has no baud rate: bytes written on one side arrive unchanged on the
other, whatever either side set. To emulate a display at 9600 baud read at 4800 honestly,
:class:`UartLine` draws the sender's bits on a time line (idle high; per character a start
bit 0, 8 data bits least significant first, an optional parity bit, 1 or 2 stop bits 1)
and samples it the way a UART receiver does: wait for a falling edge, check the start bit
half a bit later, then sample the middle of each bit at the receiver's own rate. A
character whose stop bit samples low (a framing error) is still delivered, as the Linux
serial driver does with pyserial's settings (no INPCK); a line held low reads as 0x00
bytes. The result is the framing garbage a real mismatch gives, not a made-up one.

The line is causal: :meth:`UartLine.send` puts characters on the line no earlier than
the previous ones have left; :meth:`UartLine.receive` returns the characters whose last
sample lies before a given time, so an emulator thread can deliver them as time passes.
"""

from __future__ import annotations

import bisect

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

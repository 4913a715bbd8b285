"""A force-display emulator on a pseudo-terminal, for tests and the virtual bench.

It streams one of the continuous formats at a set rate, or answers Modbus RTU reads as
one or several slaves on the same pty (an RS-485 bus). The value comes from a
:class:`TensionSource`: :class:`SettableTensionSource` here, the simulated rig's world on
the virtual bench. Faults for tests: raw bytes, garbage, bad checksums, truncated
frames, floods, silent slaves, and unplugging (the pty closes, the stable path vanishes)
and plugging back in (a new pty behind the same stable path, like /dev/serial/by-id).
Overload (a tension beyond ``overload_n``) looks as each format's manual says (see
:mod:`.parsers`); the XK3190 formats 0, 1 and 2 have none documented, so the emulated
display sends nothing while overloaded.

With ``baud`` set the display has a baud rate of its own: frames take their time on the
wire (the frame rate is capped by what the baud rate carries), and when the driver opens
the port at another rate (read from the pty's settings, which the driver's
``tcsetattr`` changes) the bytes are resampled bit by bit as a UART at the driver's rate
would receive them (:class:`scan_ros.hardware.uart.UartLine`), in both directions. A
pty carries no parity setting, so only the baud rate is emulated this way. Between frames
the line idles for at least one character time, as a display's firmware does while it
makes the next frame: on a perfectly periodic stream without any idle a receiver that
started mid-character could stay out of step for good.

All pty I/O happens on the emulator's own thread; the public methods hand it work.
"""

from __future__ import annotations

import collections
import math
import os
import queue
import random
import select
import struct
import threading
import time
from collections.abc import Callable

from scan_ros.hardware.interfaces import TensionSource
from scan_ros.hardware.loadcell.parsers import (
    CONTINUOUS_FORMATS,
    FORMATS,
    RegisterFormat,
    modbus_crc16,
    with_crc,
    xor_checksum,
)
from scan_ros.hardware.loadcell.units import from_newtons
from scan_ros.hardware.pty_pair import PtyPair
from scan_ros.hardware.uart import UartLine, line_baud

ASCII_STYLES = ('status', 'a12e', 'plain')


class SettableTensionSource(TensionSource):
    """Constant tensions per channel, changed with :meth:`set` (thread-safe)."""

    def __init__(self, values: dict[str, float] | None = None, default_n: float = 0.0) -> None:
        self._values = dict(values or {})
        self._default = default_n
        self._lock = threading.Lock()

    def set(self, channel: str, tension_n: float) -> None:
        with self._lock:
            self._values[channel] = float(tension_n)

    def tension_n(self, channel: str, now_s: float) -> float:
        with self._lock:
            return self._values.get(channel, self._default)


# ---- frames a display sends ------------------------------------------------------------

def encode_ascii_line(value: float, unit_text: str, decimals: int, *, style: str = 'status',
                      checksum: bool = False, stable: bool = True, net: bool = False,
                      overload: bool = False) -> bytes:
    """One ``ascii_line`` frame with CR LF (``value`` in display units)."""
    sign = '-' if value < 0 else '+'
    if style == 'status':
        head = f"{'OL' if overload else 'ST' if stable else 'US'},{'NT' if net else 'GS'},"
        number = sign + ' ' * 7 if overload else f'{sign}{abs(value):7.{decimals}f}{unit_text}'
        body = head + number
    elif style == 'a12e':
        number = f'{abs(value):07.{decimals}f}'
        if value < 0:
            number = '-' + number[1:]
        body = ('WN' if net else 'WG') + ('     OL' if overload else number) + unit_text
        checksum = True
    elif style == 'plain':
        body = 'OL' if overload else f'{value:+.{decimals}f} {unit_text}'
    else:
        raise ValueError(f'unknown ascii style {style!r} (one of {", ".join(ASCII_STYLES)})')
    raw = body.encode('ascii')
    if checksum:
        raw += f'{xor_checksum(raw):02X}'.encode('ascii')
    return raw + b'\r\n'


def encode_xk3190_stx(value: float, decimals: int) -> bytes:
    """XK3190 format 0: STX sign 6 digits decimals XOR ETX."""
    digits = min(999999, round(abs(value) * 10 ** decimals))
    payload = f"{'-' if value < 0 else '+'}{digits:06d}{decimals}".encode('ascii')
    return b'\x02' + payload + f'{xor_checksum(payload):02X}'.encode('ascii') + b'\x03'


def encode_xk3190_eq(value: float, decimals: int, reversed_digits: bool) -> bytes:
    """XK3190 format 1 (reversed digits, sign last) or 2 ('=' sign digits)."""
    limit = 10 ** (7 - (decimals + 1 if decimals else 0)) - 10 ** -decimals
    shown = f'{min(abs(value), limit):07.{decimals}f}'
    sign = '-' if value < 0 else '0'
    text = shown[::-1] + sign if reversed_digits else sign + shown
    return b'=' + text.encode('ascii')


# ---- the emulator ------------------------------------------------------------------------

class LoadCellEmulator:
    """One force display (continuous formats) or one RS-485 bus of Modbus slaves.

    Continuous formats need ``channel``; ``modbus_rtu`` needs ``slaves``: slave id ->
    {first register of a value pair: channel}. ``link_path``, when given, is a symlink
    kept pointing at the current pty: the stable path a driver should open.
    """

    def __init__(self, source: TensionSource, channel: str | None = None, *,
                 fmt: str = 'ascii_line', rate_hz: float = 50.0, unit: str = 'kg',
                 unit_text: str | None = None, decimals: int = 3,
                 ascii_style: str = 'status', checksum: bool = False,
                 overload_n: float = math.inf,
                 slaves: dict[int, dict[int, str]] | None = None,
                 register_format: RegisterFormat | None = None,
                 functions: tuple[int, ...] = (3, 4), reply_delay_s: float = 0.0,
                 link_path: str | None = None, seed: int = 0, baud: int | None = None,
                 repeat: int = 1,
                 damage: Callable[[int, bytes], bytes] | None = None) -> None:
        if fmt not in FORMATS:
            raise ValueError(f'unknown load-cell format {fmt!r}')
        if fmt in CONTINUOUS_FORMATS and channel is None:
            raise ValueError(f'{fmt} emulator needs a channel')
        if fmt == 'modbus_rtu' and not slaves:
            raise ValueError('modbus_rtu emulator needs slaves')
        if ascii_style not in ASCII_STYLES:
            raise ValueError(f'unknown ascii style {ascii_style!r}')
        self.source = source
        self.channel = channel
        self.fmt = fmt
        self.rate_hz = rate_hz
        self.unit = unit
        self.unit_text = unit if unit_text is None else unit_text
        self.decimals = decimals
        self.ascii_style = ascii_style
        self.checksum = checksum
        self.overload_n = overload_n
        self.slaves = {sid: dict(regs) for sid, regs in (slaves or {}).items()}
        self.register_format = register_format or RegisterFormat()
        self.functions = tuple(functions)
        self.reply_delay_s = reply_delay_s
        self.link_path = link_path
        self.baud = baud
        self.repeat = max(1, int(repeat))     # each reading sent this many times
        self.stable = True
        self.net = False
        self._line = UartLine(baud) if baud else None   # display -> driver
        self._repeats_left = 0
        self._held: tuple[float, bool] = (0.0, False)
        # every frame's shown value (±inf for overload): the truth for fault tests
        self.damage = damage          # (frame index, frame) -> the bytes to send instead
        self.sent_values: collections.deque[float] = collections.deque(maxlen=100_000)
        # counters
        self.frames_sent = 0
        self.requests = 0
        self.bad_requests = 0
        self.bytes_dropped = 0
        self._rng = random.Random(seed)
        self._pty: PtyPair | None = None
        self._rx = b''
        self._corrupt: list[str] = []
        self._muted: set[int] = set()
        self._flood_until = 0.0
        self._flood_garbage = True
        self._jobs: queue.Queue[tuple[Callable[[], object], threading.Event, list]] = \
            queue.Queue()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---- life cycle ------------------------------------------------------------------

    @property
    def path(self) -> str:
        """What a driver opens: the stable link if there is one, else the pty."""
        if self.link_path:
            return self.link_path
        if self._pty is None:
            raise RuntimeError('emulator not started')
        return self._pty.path

    @property
    def pty_path(self) -> str | None:
        pty = self._pty
        return None if pty is None else pty.path

    @property
    def plugged(self) -> bool:
        return self._pty is not None

    def start(self) -> LoadCellEmulator:
        self._plug()
        self._thread = threading.Thread(target=self._run, name='loadcell-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._unplug()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> LoadCellEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- faults (thread-safe) --------------------------------------------------------

    def listener_baud(self) -> float | None:
        """The baud rate the driver set on its end of the pty (None when unknown)."""
        pty = self._pty
        return None if pty is None else line_baud(pty.master_fd)

    def unplug(self) -> None:
        """Close the pty (the driver's port fails) and remove the stable link."""
        self._call(self._unplug)

    def replug(self) -> None:
        """A new pty; the stable link points at it."""
        self._call(self._plug)

    def inject(self, data: bytes) -> None:
        """Send raw bytes now."""
        self._call(lambda: self._write(data))

    def inject_garbage(self, n: int = 64) -> None:
        """Send ``n`` random bytes now."""
        self._call(lambda: self._write(bytes(self._rng.randrange(256) for _ in range(n))))

    def corrupt_next(self, count: int = 1, kind: str = 'checksum') -> None:
        """The next ``count`` frames or replies: ``checksum`` = wrong checksum/CRC
        (formats that have one), ``partial`` = only their first half is sent."""
        if kind not in ('checksum', 'partial'):
            raise ValueError(f'unknown corruption {kind!r}')
        self._call(lambda: self._corrupt.extend([kind] * count))

    def flood(self, seconds: float, garbage: bool = True) -> None:
        """Write as fast as the pty takes, for ``seconds``: random bytes or valid frames."""
        def arm() -> None:
            self._flood_until = time.monotonic() + seconds
            self._flood_garbage = garbage
        self._call(arm)

    def mute(self, slave_id: int, muted: bool = True) -> None:
        """A Modbus slave that stops (or resumes) answering."""
        self._call(lambda: (self._muted.add if muted else self._muted.discard)(slave_id))

    # ---- thread ----------------------------------------------------------------------

    def _call(self, fn: Callable[[], object]) -> None:
        if self._thread is None or not self._thread.is_alive():
            fn()
            return
        done = threading.Event()
        self._jobs.put((fn, done, []))
        self._wake()
        if not done.wait(timeout=2.0):
            raise RuntimeError('load-cell emulator thread does not respond')

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b'x')
        except OSError:
            pass

    def _run(self) -> None:
        period = 1.0 / self.rate_hz if self.rate_hz > 0 else math.inf
        next_frame = time.monotonic()
        streaming = self.fmt in CONTINUOUS_FORMATS
        while not self._stop.is_set():
            while True:
                try:
                    fn, done, _ = self._jobs.get_nowait()
                except queue.Empty:
                    break
                try:
                    fn()
                finally:
                    done.set()
            now = time.monotonic()
            if now < self._flood_until and self._pty is not None:
                self._flood_chunk()
                continue
            if streaming and now >= next_frame:
                if self._pty is not None:
                    self._send(self._frame(now), now)
                next_frame = max(next_frame + period, now - period)
                if self._line is not None:      # the wire carries one frame at a time,
                    # and a display's firmware leaves a character of idle between frames
                    # (a receiver that started mid-character finds its step again there)
                    next_frame = max(next_frame, self._line.free_at_s + self._line.char_s)
            wait = max(0.0, next_frame - time.monotonic()) if streaming else 0.2
            if self._line is not None and self._line.busy:
                self._deliver(time.monotonic())
                wait = min(wait, 0.005)
            fds = [self._wake_r] + ([self._pty.master_fd] if self._pty is not None else [])
            try:
                ready, _, _ = select.select(fds, [], [], min(wait, 0.2))
            except (OSError, ValueError):
                continue
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 4096)
                except OSError:
                    pass
            if self._pty is not None and self._pty.master_fd in ready:
                self._receive()

    # ---- the wire (with ``baud``) ------------------------------------------------------

    def _send(self, data: bytes, now: float) -> None:
        """Frames onto the wire: at once without ``baud``; else at the display's rate,
        resampled at the driver's rate when the two differ."""
        line = self._line
        if line is None:
            self._write(data)
            return
        if self.listener_baud() in (None, self.baud) and not line.busy:
            line.occupy(len(data), now)           # same rate: the bytes arrive as sent
            self._write(data)
        else:
            line.send(data, now)
            self._deliver(now)

    def _deliver(self, now: float) -> None:
        """What the driver's UART has received from the wire by ``now``."""
        line = self._line
        if line.busy:
            self._write(line.receive(self.listener_baud() or self.baud, now))

    def _burst(self, data: bytes, tx_baud: int | None, rx_baud: int | None) -> bytes:
        """A burst with silence around it (a Modbus request or reply) as the other end's
        UART receives it."""
        if not tx_baud or not rx_baud or tx_baud == rx_baud:
            return data
        line = UartLine(tx_baud)
        end = line.send(data, 0.0)
        return line.receive(rx_baud, end + 12.0 / min(tx_baud, rx_baud))

    def _plug(self) -> None:
        if self._pty is not None:
            return
        self._pty = PtyPair()
        self._rx = b''
        if self.link_path:
            tmp = f'{self.link_path}.{os.getpid()}.tmp'
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self._pty.path, tmp)
            os.replace(tmp, self.link_path)

    def _unplug(self) -> None:
        if self.link_path:
            try:
                os.unlink(self.link_path)
            except FileNotFoundError:
                pass
        if self._pty is not None:
            self._pty.close()
            self._pty = None

    def _write(self, data: bytes) -> None:
        if self._pty is None or not data:
            return
        try:
            sent = os.write(self._pty.master_fd, data)
        except BlockingIOError:
            sent = 0
        except OSError:
            return
        self.bytes_dropped += len(data) - sent

    def _flood_chunk(self) -> None:
        if self._flood_garbage:
            chunk = self._rng.randbytes(1024)
        else:
            frame = self._frame(time.monotonic())
            chunk = frame * max(1, 1024 // max(1, len(frame)))
        try:
            select.select([], [self._pty.master_fd], [], 0.01)
        except (OSError, ValueError):
            return
        self._write(chunk)

    # ---- continuous frames -----------------------------------------------------------

    def _display_value(self, channel: str, now: float) -> tuple[float, bool]:
        force = self.source.tension_n(channel, now)
        overload = abs(force) > self.overload_n or not math.isfinite(force)
        value = 0.0 if overload else round(from_newtons(force, self.unit), self.decimals)
        return value + 0.0, overload

    def _frame(self, now: float) -> bytes:
        if self._repeats_left > 0:            # the display has no new conversion yet
            self._repeats_left -= 1
            value, overload = self._held
        else:
            value, overload = self._held = self._display_value(self.channel, now)
            self._repeats_left = self.repeat - 1
        if overload and self.fmt != 'ascii_line':
            return b''      # no overload frame is documented for XK3190 formats 0, 1, 2
        corrupt = self._corrupt.pop(0) if self._corrupt else None
        if self.fmt == 'ascii_line':
            frame = encode_ascii_line(value, self.unit_text, self.decimals,
                                      style=self.ascii_style, checksum=self.checksum,
                                      stable=self.stable, net=self.net, overload=overload)
            if corrupt == 'checksum' and (self.checksum or self.ascii_style == 'a12e'):
                frame = frame[:-4] + _flip_hex(frame[-4:-2]) + b'\r\n'
        elif self.fmt == 'xk3190_stx':
            frame = encode_xk3190_stx(value, self.decimals)
            if corrupt == 'checksum':
                frame = frame[:9] + _flip_hex(frame[9:11]) + frame[11:]
        else:
            frame = encode_xk3190_eq(value, self.decimals, self.fmt == 'xk3190_eq_reversed')
        if corrupt == 'partial':
            frame = frame[:len(frame) // 2]
        self.sent_values.append(math.copysign(math.inf, value or 1.0) if overload else value)
        if self.damage is not None:
            frame = self.damage(self.frames_sent, frame)
        self.frames_sent += 1
        return frame

    # ---- Modbus slave ----------------------------------------------------------------

    def _receive(self) -> None:
        try:
            data = os.read(self._pty.master_fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if self.fmt != 'modbus_rtu':
            return                    # a streaming display ignores what it is sent
        if self.baud:
            data = self._burst(data, self.listener_baud(), self.baud)
        self._rx = (self._rx + data)[-512:]
        while len(self._rx) >= 8:
            request, rest = self._rx[:8], self._rx[8:]
            if modbus_crc16(request[:6]) != struct.unpack('<H', request[6:8])[0]:
                self.bad_requests += 1
                self._rx = b''        # lost framing: wait for the bus to go quiet
                return
            self._rx = rest
            self.requests += 1
            reply = self._reply(request)
            if reply:
                if self.reply_delay_s > 0:
                    time.sleep(self.reply_delay_s)
                if self.baud:
                    reply = self._burst(reply, self.baud, self.listener_baud())
                self._write(reply)

    def _reply(self, request: bytes) -> bytes | None:
        slave, function, register, count = struct.unpack('>BBHH', request[:6])
        if slave not in self.slaves or slave in self._muted:
            return None               # another device's address, or broadcast: stay silent
        if function not in self.functions:
            return with_crc(bytes((slave, function | 0x80, 1)))
        registers = self.slaves[slave]
        now = time.monotonic()
        words: dict[int, bytes] = {}
        for first, channel in registers.items():
            value, overload = self._display_value(channel, now)
            if overload:
                value = math.copysign(math.inf, self.source.tension_n(channel, now))
            data = self.register_format.encode(value)
            words[first], words[first + 1] = data[:2], data[2:]
        if count < 1 or count > 125 or any(r not in words
                                          for r in range(register, register + count)):
            return with_crc(bytes((slave, function | 0x80, 2)))
        payload = b''.join(words[r] for r in range(register, register + count))
        reply = with_crc(bytes((slave, function, len(payload))) + payload)
        corrupt = self._corrupt.pop(0) if self._corrupt else None
        if corrupt == 'checksum':
            reply = reply[:-1] + bytes((reply[-1] ^ 0xFF,))
        elif corrupt == 'partial':
            reply = reply[:len(reply) // 2]
        return reply


def _flip_hex(field: bytes) -> bytes:
    """A different valid two-digit hex checksum."""
    return f'{int(field, 16) ^ 0x5A:02X}'.encode('ascii')

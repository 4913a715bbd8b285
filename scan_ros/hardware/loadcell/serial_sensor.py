"""pyserial backend of :class:`TensionSensor`: force displays on serial ports.

Each port is a *link* with its own parser. Continuous displays stream frames by themselves;
Modbus links are polled one request at a time, channel after channel (several slaves on
one RS-485 bus, or one per port). A port that fails (unplugged, renumbered) is closed and
reopened with a doubling back-off; the other ports keep working meanwhile. Every problem
is counted per channel and described in one line (:meth:`SerialTensionSensor.channel_status`).
"""

from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import dataclass, field, replace

import serial

from scan_ros.config import ConfigError
from scan_ros.hardware.interfaces import (
    DeviceError,
    PortLostError,
    TensionReading,
    TensionSensor,
    TensionStats,
)
from scan_ros.hardware.loadcell.config import SerialTensionConfig
from scan_ros.hardware.loadcell.diagnosis import LinkWindow, Problem, link_problem
from scan_ros.hardware.loadcell.gate import ReadingGate, WireClock, frame_force
from scan_ros.hardware.loadcell.parsers import (
    CHECKSUM,
    Frame,
    FrameError,
    FrameParser,
    ModbusReplyParser,
    RegisterFormat,
    make_parser,
    modbus_read_request,
)
from scan_ros.hardware.loadcell.units import Calibration

READ_CHUNK = 4096          # bytes per read; bounds the work per ready port
PARITIES = {'none': serial.PARITY_NONE, 'even': serial.PARITY_EVEN, 'odd': serial.PARITY_ODD}


@dataclass
class _Channel:
    name: str
    calibration: Calibration
    gate: ReadingGate
    slave_id: int = 0
    register: int = 0
    stats: TensionStats = field(default_factory=TensionStats)
    last_force_n: float | None = None     # raw force of the last frame [N]
    last_frame_s: float = 0.0             # monotonic time of the last frame
    silence_from_s: float = 0.0           # start of the silence counted for timeouts
    last_error: str = ''


def reading_stamps(read_wall_s: float, frame_sizes: list[int], char_s: float,
                   request_wall_s: float | None = None) -> list[float]:
    """The wall-clock stamps of the frames one read returned, oldest first.

    A stamp must never make a reading look fresher than it is: servo_node holds a cable
    whose tension is not fresh, so a stale value stamped fresh would be pulled on.

    * A polled value (Modbus) was measured after its request went out, so the reply is
      stamped with the request's time (``request_wall_s``): at worst older than the truth
      by the request's round trip, never younger, however late this thread read it.
    * A streaming display sends its frames one after the other. When a late read returns
      several at once, each but the last was complete earlier by the bytes that followed
      it on the wire (``char_s`` per byte); the newest is stamped at the read.
    """
    if request_wall_s is not None and math.isfinite(request_wall_s):
        return [min(request_wall_s, read_wall_s)] * len(frame_sizes)
    stamps, later = [], 0
    for size in reversed(frame_sizes):
        stamps.append(read_wall_s - later * char_s)
        later += size
    return stamps[::-1]


@dataclass
class _Link:
    path: str
    channels: list[_Channel]
    parser: FrameParser
    port: serial.Serial | None = None
    state: str = 'closed'                 # closed | open | lost
    ever_opened: bool = False
    retry_at_s: float = 0.0
    backoff_s: float = 0.0
    error: str = ''
    # what the port did lately, and the likely cause when it gave no reading
    window: LinkWindow = field(default_factory=LinkWindow)
    window_start_s: float = 0.0
    problem: Problem | None = None
    clock: WireClock | None = None        # continuous formats: when frames were complete
    # modbus polling
    next_index: int = 0
    waiting: _Channel | None = None
    reply_deadline_s: float = 0.0
    next_request_s: float = 0.0
    request_wall_s: float = math.nan      # when the pending request went out (wall clock)


class SerialTensionSensor(TensionSensor):
    """Load-cell channels read with pyserial (see :class:`SerialTensionConfig`)."""

    def __init__(self, config: SerialTensionConfig) -> None:
        config.validate()
        self.config = config
        self._lock = threading.Lock()
        fmt = RegisterFormat(config.modbus_value_type, config.modbus_word_order,
                             config.modbus_decimals)
        # one character on the wire: start bit, 8 data bits, parity, stop bits
        self._char_s = (9 + (config.parity != 'none') + config.stop_bits) / config.baud
        self._channels: dict[str, _Channel] = {}
        links: dict[str, _Link] = {}
        for i, name in enumerate(config.channels):
            channel = _Channel(name, Calibration(config.scale[i], config.offset_n[i]),
                               ReadingGate(config.template_frames, config.max_rate_n_s,
                                           config.confirm))
            if config.modbus:
                channel.slave_id = config.modbus_slave_ids[i]
                channel.register = config.modbus_registers[i]
            self._channels[name] = channel
            path = config.port_of(i)
            if path not in links:
                links[path] = _Link(path, [], make_parser(config.format, config.checksum, fmt))
                if not config.modbus:
                    links[path].clock = WireClock(self._char_s)
            links[path].channels.append(channel)
        self._links = list(links.values())
        self._link_of = {ch.name: link for link in self._links for ch in link.channels}
        # Modbus RTU: at least 3.5 character times of silence between frames
        self._gap_s = max(3.5 * 11.0 / config.baud, 0.00175)
        # a port without a single reading for this long gets its likely cause diagnosed
        self._window_s = max(1.0, config.frame_timeout_s)

    # ---- TensionSensor ------------------------------------------------------------------

    @property
    def channels(self) -> list[str]:
        return list(self._channels)

    @property
    def stats(self) -> TensionStats:
        total = TensionStats()
        for ch in self._channels.values():
            for key in ('frames', 'malformed', 'checksum_failures', 'timeouts', 'reconnects',
                        'rejected'):
                setattr(total, key, getattr(total, key) + getattr(ch.stats, key))
        return total

    def open(self) -> None:
        """Open every port; a port that fails is retried by :meth:`poll` with back-off.

        Raises :class:`PortLostError` naming the ports that could not be opened.
        """
        now = time.monotonic()
        failed = []
        for link in self._links:
            if link.state != 'open':
                link.backoff_s = 0.0
                if not self._try_open(link, now):
                    failed.append(link.error)
        if failed:
            raise PortLostError('; '.join(failed) + ' (retrying)')

    def close(self) -> None:
        for link in self._links:
            self._close_port(link)
            link.state = 'closed'

    def poll(self, timeout_s: float) -> list[TensionReading]:
        """Readings completed within ``timeout_s``; returns as soon as there are some."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            now = time.monotonic()
            readings: list[TensionReading] = []
            wake = self._service(now, readings)
            ports = {link.port.fileno(): link for link in self._links
                     if link.state == 'open' and link.port is not None}
            wait = max(0.0, min(deadline, wake) - now)
            ready: list[int] = []
            if ports:
                try:
                    ready, _, _ = select.select(list(ports), [], [], wait)
                except (OSError, ValueError) as exc:  # a descriptor went bad under us
                    for link in ports.values():
                        self._lose(link, exc, time.monotonic())
            else:
                time.sleep(wait)
            for fd in ready:
                readings += self._read(ports[fd])
            if readings or time.monotonic() >= deadline:
                return readings

    def tare(self, channels: list[str] | None = None) -> None:
        """Zero ``channels`` (all by default) at their last reading.

        Raises :class:`DeviceError` (and changes nothing) when a channel is unknown or has
        no fresh, finite reading.
        """
        names = list(self._channels) if channels is None else list(channels)
        now = time.monotonic()
        with self._lock:
            for name in names:
                ch = self._channels.get(name)
                if ch is None:
                    raise DeviceError(f'tare: unknown channel {name!r}')
                if ch.last_force_n is None or now - ch.last_frame_s > self.config.frame_timeout_s:
                    raise DeviceError(f'tare: {name} has no fresh reading')
                if not math.isfinite(ch.last_force_n):
                    raise DeviceError(f'tare: {name} is overloaded')
            for name in names:
                ch = self._channels[name]
                ch.calibration.tare(ch.last_force_n)

    # ---- extras for diagnostics and run-time calibration ---------------------------------

    def set_calibration(self, channel: str, scale: float, offset_n: float) -> None:
        """Change a channel's gain and offset (the tare is kept)."""
        with self._lock:
            cal = self._channels[channel].calibration
            cal.scale, cal.offset_n = float(scale), float(offset_n)

    def channel_stats(self, channel: str) -> TensionStats:
        return replace(self._channels[channel].stats)

    def channel_status(self, channel: str) -> dict[str, object]:
        """Port, port state, counters and the last problem of one channel."""
        ch = self._channels[channel]
        link = self._link_of[channel]
        info: dict[str, object] = {'port': link.path, 'port_state': link.state}
        info.update(vars(replace(ch.stats)))
        info['tare_n'] = ch.calibration.tare_n
        info['rejected_layout'] = ch.gate.rejected
        info['held_jumps'] = ch.gate.held
        info['layouts'] = ' / '.join(ch.gate.template.learned)
        info['last_error'] = link.error if link.state == 'lost' else ch.last_error
        problem = link.problem if link.state == 'open' else None
        info['problem'] = problem.message if problem else ''
        info['problem_kind'] = problem.kind if problem else ''
        return info

    # ---- internals -----------------------------------------------------------------------

    def _service(self, now: float, readings: list[TensionReading]) -> float:
        """Reconnects, Modbus requests and timeouts due at ``now``; returns the next due time."""
        wake = now + 1.0
        for link in self._links:
            if link.state == 'lost':
                if now >= link.retry_at_s:
                    self._try_open(link, now)
                if link.state == 'lost':
                    wake = min(wake, link.retry_at_s)
                    continue
            if link.state != 'open':
                continue
            wake = min(wake, self._diagnose(link, now))
            if self.config.modbus:
                wake = min(wake, self._modbus_step(link, now, readings))
            else:
                timeout = self.config.frame_timeout_s
                for ch in link.channels:
                    if now - ch.silence_from_s >= timeout:
                        ch.stats.timeouts += 1
                        ch.last_error = f'no frame from {link.path} for {timeout:g} s'
                        ch.silence_from_s = now
                    wake = min(wake, ch.silence_from_s + timeout)
        return wake

    def _diagnose(self, link: _Link, now: float) -> float:
        """Close the port's window when it is due: a window without readings gets its
        likely cause (see :mod:`.diagnosis`); returns when the next window closes."""
        due = link.window_start_s + self._window_s
        if now < due:
            return due
        window = link.window
        if window.readings:
            link.problem = None
        else:
            gate = link.channels[0].gate
            link.problem = link_problem(self.config.format, link.path, window,
                                        round(now - link.window_start_s, 1), gate.reason,
                                        self.config.template_frames)
        link.window = LinkWindow()
        link.window_start_s = now
        return now + self._window_s

    def _modbus_step(self, link: _Link, now: float, readings: list[TensionReading]) -> float:
        parser = link.parser
        assert isinstance(parser, ModbusReplyParser)
        ch = link.waiting
        if ch is not None:
            if now < link.reply_deadline_s:
                return link.reply_deadline_s
            readings += self._read(link)      # a reply may be waiting if we were held up
            if link.state != 'open':
                return link.retry_at_s
            if link.waiting is None:
                return now
            ch.stats.timeouts += 1
            ch.last_error = (f'no reply from slave {ch.slave_id} on {link.path} within '
                             f'{self.config.response_timeout_s:g} s')
            parser.reset()
            link.waiting = None
            link.next_request_s = max(link.next_request_s, now + self._gap_s)
        if now < link.next_request_s:
            return link.next_request_s
        ch = link.channels[link.next_index]
        link.next_index = (link.next_index + 1) % len(link.channels)
        request = modbus_read_request(ch.slave_id, self.config.modbus_function, ch.register)
        try:
            link.port.reset_input_buffer()
            link.request_wall_s = time.time()
            link.port.write(request)
        except serial.SerialTimeoutException:
            ch.stats.timeouts += 1
            ch.last_error = f'write to {link.path} timed out'
            link.next_request_s = now + self._gap_s
            return link.next_request_s
        except (serial.SerialException, OSError) as exc:
            self._lose(link, exc, now)
            return link.retry_at_s
        parser.expect(ch.slave_id, self.config.modbus_function, 2, request)
        link.window.requests += 1
        link.waiting = ch
        link.reply_deadline_s = now + self.config.response_timeout_s
        link.next_request_s = now + 1.0 / (self.config.poll_hz * len(link.channels))
        return link.reply_deadline_s

    def _read(self, link: _Link) -> list[TensionReading]:
        try:
            data = link.port.read(READ_CHUNK)
        except (serial.SerialException, OSError) as exc:
            self._lose(link, exc, time.monotonic())
            return []
        if not data:
            return []
        now = time.monotonic()
        read_wall_s = time.time()
        modbus = self.config.modbus
        target = link.waiting if modbus else link.channels[0]
        window = link.window
        window.add_bytes(data)
        replies_before = getattr(link.parser, 'replies', 0)
        readings = []
        events = link.parser.feed(data)
        stamps = iter(reading_stamps(read_wall_s, [e.size for e in events
                                                   if isinstance(e, Frame)],
                                     self._char_s, link.request_wall_s if modbus else None))
        for event in events:
            ch = target or link.channels[(link.next_index - 1) % len(link.channels)]
            if isinstance(event, Frame):
                window.frames += 1
                reading = self._offer(link, ch, event, now, next(stamps))
                if reading is not None:
                    readings.append(reading)
            elif isinstance(event, FrameError):
                ch.gate.interrupt()
                if event.kind == CHECKSUM:
                    ch.stats.checksum_failures += 1
                else:
                    ch.stats.malformed += 1
                ch.last_error = event.message
        window.replies += getattr(link.parser, 'replies', 0) - replies_before
        if readings:
            window.readings += len(readings)
            link.problem = None
        if modbus and link.waiting is not None and not link.parser.waiting:
            link.waiting = None                     # reply (or error) complete
            link.next_request_s = max(link.next_request_s, now + self._gap_s)
        return readings

    def _offer(self, link: _Link, ch: _Channel, frame: Frame, now: float,
               stamp: float) -> TensionReading | None:
        """The frame's reading, or None when the gate keeps it back (counted)."""
        force, resolution = frame_force(frame, self.config.unit)
        ch.stats.frames += 1
        t = now if link.clock is None else link.clock.stamp(frame.size, now)
        if not ch.gate.offer(frame, force, t, resolution):
            ch.stats.rejected = ch.gate.rejected + ch.gate.held
            if ch.gate.reason:
                ch.last_error = ch.gate.reason
            return None
        return self._reading(ch, frame, force, now, stamp)

    def _reading(self, ch: _Channel, frame: Frame, force: float, now: float,
                 stamp: float) -> TensionReading:
        with self._lock:
            ch.last_force_n = force
            ch.last_frame_s = ch.silence_from_s = now
            tension = ch.calibration.apply(force) if math.isfinite(force) else force
        if frame.overload:
            ch.last_error = 'display reports overload'
        return TensionReading(ch.name, tension, stamp, frame.stable)

    def _try_open(self, link: _Link, now: float) -> bool:
        cfg = self.config
        try:
            port = serial.Serial(link.path, cfg.baud, bytesize=serial.EIGHTBITS,
                                 parity=PARITIES[cfg.parity],
                                 stopbits=serial.STOPBITS_TWO if cfg.stop_bits == 2
                                 else serial.STOPBITS_ONE,
                                 timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._lost(link, f'{link.path}: cannot open ({_one_line(exc)})', now)
            return False
        link.port = port
        link.state = 'open'
        link.error = ''
        link.backoff_s = 0.0
        link.parser.reset()
        link.waiting = None
        link.next_request_s = now
        link.window = LinkWindow()
        link.window_start_s = now
        link.problem = None
        if link.clock is not None:
            link.clock.reset()
        for ch in link.channels:
            ch.gate.reset()
            ch.silence_from_s = now
            if link.ever_opened:
                ch.stats.reconnects += 1
        link.ever_opened = True
        return True

    def _lose(self, link: _Link, exc: BaseException, now: float) -> None:
        self._close_port(link)
        self._lost(link, f'{link.path}: port lost ({_one_line(exc)})', now)
        link.ever_opened = True

    def _lost(self, link: _Link, message: str, now: float) -> None:
        cfg = self.config
        link.state = 'lost'
        link.error = message
        link.waiting = None
        link.parser.reset()
        link.backoff_s = min(cfg.reconnect_max_s,
                             max(cfg.reconnect_min_s, 2.0 * link.backoff_s))
        link.retry_at_s = now + link.backoff_s

    @staticmethod
    def _close_port(link: _Link) -> None:
        if link.port is not None:
            try:
                link.port.close()
            except (serial.SerialException, OSError):
                pass
            link.port = None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def make_serial_sensor(config: SerialTensionConfig) -> SerialTensionSensor:
    """Build the sensor; configuration problems raise :class:`ConfigError` (one line)."""
    try:
        return SerialTensionSensor(config)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None

"""A bus of emulated MX-28 servos on a pseudo-terminal, for dynamixel_sdk to talk to.

Each servo has the memory of its control table (:mod:`.control_table`) and answers
Protocol 1.0 or 2.0: PING, READ, WRITE, REG_WRITE/ACTION, SYNC_WRITE, BULK_READ, SYNC_READ
(2.0) and REBOOT (2.0), with status errors (checksum/CRC, angle limit, range, access,
undefined instruction), the status return level and the physics of a :class:`ServoPlant`.

Timing is what a real bus gives: each byte takes 10 bits at the configured baud, a servo
answers after its return delay time (2 us per unit of its register), and in a BULK_READ or
SYNC_READ each servo waits for the previous one's status packet (so a missing servo silences
the ones after it). Requests queue behind whatever is still on the wire.

The servos enforce their own speed limit (P1 Moving Speed, P2 Profile Velocity: the plant
turns no faster toward the goal) and, on Protocol 2.0, the Bus Watchdog (address 98, 20 ms
units): with torque on and the watchdog armed, a servo that receives no instruction packet
(addressed to it or broadcast) for that long stops where it is (its goal becomes its present
position), the register reads -1 and goal writes are refused with a Data Range error until
0 is written to it. The watchdog is checked on every packet and every 10 ms in between.

The line has a baud rate too: the servos listen at the rate of their Baud Rate register
(P1: 2 Mbit/s / (value + 1), so "57600" is really 57 142), and the driver's rate is read from
the pty. Bytes sent at another rate are passed through a bit-level UART model
(:func:`scan_ros.hardware.uart.reframe`), so at the wrong baud the servos see garbage and
stay silent, as on a real bus; rates within a UART's tolerance pass unchanged.

Modes: in P1 wheel mode and P2 velocity/PWM mode goal positions are stored but do nothing
(the servo holds where it is; the emulator does not model spinning at a speed). Every
instruction that could change a servo (WRITE, REG_WRITE, ACTION, SYNC/BULK_WRITE, REBOOT,
FACTORY_RESET, CLEAR) is counted in ``counters['write_instructions']``, whoever it is for.

:meth:`DynamixelEmulator.attach` puts a second emulator's servos (another protocol or baud
rate) on the same port: a mixed bus.

``unplug()`` closes the pty, so the driver's port fails and its path vanishes; ``replug()``
makes a new pty. Give ``link_path`` to get a stable symlink (like /dev/serial/by-id/...)
that always points at the current pty, so a driver can reopen the same name.
"""

from __future__ import annotations

import collections
import math
import os
import select
import sys
import threading
import time

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import packets as pk
from scan_ros.hardware.dynamixel import servo_modes
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant
from scan_ros.hardware.interfaces import ServoPlant
from scan_ros.hardware.pty_pair import PtyPair
from scan_ros.hardware.uart import line_baud, reframe

FAULTS = {'overload': ('P1_OVERLOAD', 'P2_HW_OVERLOAD'),
          'overheating': ('P1_OVERHEATING', 'P2_HW_OVERHEATING'),
          'voltage': ('P1_VOLTAGE', 'P2_HW_VOLTAGE')}
_P2_GOALS_IGNORED = frozenset(value for value, mode in ct.P2_OPERATING_MODES.items()
                              if mode in servo_modes.GOALS_IGNORED)
WRITE_INSTRUCTIONS = frozenset({pk.WRITE, pk.REG_WRITE, pk.ACTION, pk.FACTORY_RESET,
                                pk.REBOOT, pk.CLEAR, pk.SYNC_WRITE, pk.BULK_WRITE})
_STALE_BYTES_S = 0.05    # a partial packet older than this is line noise
_GOALS = ('goal_pwm', 'goal_velocity', 'goal_position')
SWITCH_INTERVAL_S = 0.0005


class _Servo:
    def __init__(self, servo_id: int, table: ct.ControlTable) -> None:
        self.servo_id = servo_id
        self.table = table
        self.memory = bytearray(table.memory_size)
        for reg in table.registers.values():
            if reg.default is not None:
                self.put(reg, reg.default)
        self.put(table['id'], servo_id)
        self.injected: set[str] = set()
        self.latched = 0          # hardware error bits that shut the servo down
        self.conditions = 0       # hardware error bits present this instant
        self.registered: tuple[int, bytes] | None = None
        self.last_packet_s: float | None = None   # arrival of its last instruction packet
        self.speed_limit_rad_s: float | None = None   # as last given to the plant

    def get(self, reg: ct.Register) -> int:
        return int.from_bytes(self.memory[reg.address:reg.address + reg.size], 'little')

    def put(self, reg: ct.Register, raw: int) -> None:
        self.memory[reg.address:reg.address + reg.size] = \
            (raw & ((1 << (8 * reg.size)) - 1)).to_bytes(reg.size, 'little')

    def value(self, name: str) -> int:
        reg = self.table[name]
        return reg.to_count(self.get(reg))

    def set_value(self, name: str, count: int) -> None:
        reg = self.table[name]
        self.put(reg, reg.to_raw(count))

    def resolve(self, address: int) -> int:
        """P2 indirect data -> the address it points at; other addresses unchanged."""
        for addr_base, data_base, slots in self.table.indirect:
            if data_base <= address < data_base + slots:
                slot = addr_base + 2 * (address - data_base)
                return self.memory[slot] | (self.memory[slot + 1] << 8)
        return address

    def read(self, address: int, length: int) -> bytes:
        if not self.table.indirect:
            return bytes(self.memory[address:address + length])
        return bytes(self.memory[self.resolve(a)] for a in range(address, address + length))


class DynamixelEmulator:
    """Emulated servos on one pty; runs in its own thread between ``start()`` and ``stop()``."""

    def __init__(self, protocol: str | float = '1.0',
                 servo_ids: tuple[int, ...] | list[int] = (1, 2),
                 plant: ServoPlant | None = None, baud_rate: int = 1000000,
                 return_delay_s: float | None = None, wire_timing: bool = True,
                 link_path: str | None = None, plant_zero_rad: float = math.pi) -> None:
        self.table = ct.table_for(protocol)
        self.protocol = self.table.protocol          # '1.0' or '2.0'
        self.plant = plant if plant is not None else FiniteSpeedPlant()
        self.baud_rate = baud_rate
        self.wire_timing = wire_timing
        self.link_path = link_path
        self.plant_zero_rad = plant_zero_rad
        self.servos = {i: _Servo(i, self.table) for i in servo_ids}
        self.extra_delay_s = 0.0      # added to every reply: a slow servo, for tests
        self.received: collections.deque[pk.Packet] = collections.deque(maxlen=256)
        self.counters = collections.Counter()
        self._lock = threading.RLock()
        self._decoder = pk.Decoder(self.protocol)
        self._pty: PtyPair | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._unplug_request = threading.Event()
        self._unplugged = threading.Event()
        self._wire_free_at = 0.0
        self._last_bytes_at = 0.0
        self._looked_at: float | None = None
        self._attached: list[DynamixelEmulator] = []
        self._host: DynamixelEmulator | None = None     # the emulator whose port this is on
        self._epoch = time.monotonic()
        now = time.monotonic()
        self.line_rate = float(baud_rate)    # the servos' real UART rate (set per register)
        for servo in self.servos.values():
            if return_delay_s is not None:
                servo.set_value('return_delay_time', round(return_delay_s / 2e-6))
            self.line_rate = self._set_baud_register(servo)
            state = self.plant.update(servo.servo_id, 0.0, False, now)
            servo.set_value('goal_position', self._counts(state.position_rad))
            self._refresh(servo, now)

    # -- public API -----------------------------------------------------------------------

    @property
    def path(self) -> str:
        """What a driver opens: the stable link if configured, else the current pty."""
        if self._host is not None:
            return self._host.path
        if self.link_path:
            return self.link_path
        if self._pty is None:
            raise RuntimeError('emulator is unplugged: no port')
        return self._pty.path

    @property
    def plugged(self) -> bool:
        return self._pty is not None

    def attach(self, other: DynamixelEmulator) -> DynamixelEmulator:
        """Put ``other``'s servos on this port too (before start()); this emulator's thread
        then serves both. Returns self."""
        if other._thread is not None or other is self or other._host is not None:
            raise RuntimeError('attach an emulator that is not started or attached elsewhere')
        other._host = self
        self._attached.append(other)
        return self

    def start(self) -> DynamixelEmulator:
        if self._host is not None:
            raise RuntimeError('an attached emulator runs on its host\'s thread')
        # In the driver's process this thread competes for the GIL with the driver and
        # whatever else runs; a 5 ms switch interval would delay replies past the SDK's
        # timeouts, so hand the GIL over at least every 0.5 ms (process-wide, harmless).
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        self.replug()
        self._running = True
        self._thread = threading.Thread(target=self._run, name='dxl-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_pty()

    def __enter__(self) -> DynamixelEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def unplug(self) -> None:
        """Pull the USB cable: the pty closes and the port path disappears."""
        if self._thread is None or not self._thread.is_alive():
            self._close_pty()
            return
        self._unplugged.clear()
        self._unplug_request.set()
        self._unplugged.wait(timeout=2.0)

    def replug(self) -> str:
        """Plug back in: a new pty (a new /dev/pts/N), the link re-pointed to it."""
        with self._lock:
            if self._pty is not None:
                return self._pty.path
            pty = PtyPair()
            if self.link_path:
                tmp = f'{self.link_path}.{os.getpid()}.tmp'
                if os.path.lexists(tmp):
                    os.unlink(tmp)
                os.symlink(pty.path, tmp)
                os.replace(tmp, self.link_path)
            self._decoder.reset()
            self._pty = pty
            return pty.path

    def read(self, servo_id: int, name: str) -> int:
        """A register's value as a signed count (test access, no bus traffic)."""
        with self._lock:
            servo = self.servos[servo_id]
            self._refresh(servo, time.monotonic())
            return servo.value(name)

    def write(self, servo_id: int, name: str, count: int) -> None:
        """Set a register directly (test access, no checks)."""
        with self._lock:
            self.servos[servo_id].set_value(name, count)

    def set_mode(self, servo_id: int, mode: str) -> None:
        """P1 joint / wheel / multi_turn (angle limits), P2 position / velocity / pwm /
        extended_position ... (Operating Mode); test access, no bus traffic."""
        with self._lock:
            for name, count in servo_modes.mode_registers(self.table, mode).items():
                self.servos[servo_id].set_value(name, count)

    def inject(self, servo_id: int, fault: str, active: bool = True) -> None:
        """Start or end a condition: 'overload', 'overheating' or 'voltage'."""
        if fault not in FAULTS:
            raise ValueError(f'unknown fault {fault!r} (one of {", ".join(FAULTS)})')
        with self._lock:
            servo = self.servos[servo_id]
            (servo.injected.add if active else servo.injected.discard)(fault)
            self._refresh(servo, time.monotonic())

    def position_rad(self, servo_id: int) -> float:
        """The shaft angle the plant reports, in the plant's frame."""
        return self.read(servo_id, 'present_position') * ct.RAD_PER_COUNT - self.plant_zero_rad

    # -- thread -----------------------------------------------------------------------------

    def _run(self) -> None:
        while self._running:
            if self._unplug_request.is_set():
                self._close_pty()
                self._unplug_request.clear()
                self._unplugged.set()
            pty = self._pty
            if pty is None or pty.closed:
                time.sleep(0.005)
                continue
            try:
                ready, _, _ = select.select([pty.master_fd], [], [], 0.01)
                data = os.read(pty.master_fd, 4096) if ready else b''
            except OSError:
                time.sleep(0.005)
                continue
            now = time.monotonic()
            # these bytes came after the previous look at the pty: for the watchdog they
            # count from then, so a late emulator thread never fires it
            earliest, self._looked_at = self._looked_at or now, now
            host_baud = line_baud(pty.master_fd) if data else None
            for emu in (self, *self._attached):
                emu._receive(pty, data, now, host_baud, earliest)

    def _receive(self, pty: PtyPair, data: bytes, now: float, host_baud: float | None,
                 earliest: float | None = None) -> None:
        """Bytes from the driver (sent at ``host_baud``; None: unknown, taken as ours),
        arrived at ``now`` but maybe as early as ``earliest``."""
        if not data:
            if self._decoder.buffer and now - self._last_bytes_at > _STALE_BYTES_S:
                self.counters['stale_bytes'] += len(self._decoder.buffer)
                self._decoder.reset()
            self._watch(now)
            return
        self._last_bytes_at = now
        if host_baud is not None:
            heard = reframe(data, host_baud, self.line_rate)
            if heard != data:
                self.counters['wrong_baud_bytes'] += len(data)
            data = heard
        for packet in self._decoder.feed(data):
            self._handle(pty, packet, now, host_baud, earliest)

    def _close_pty(self) -> None:
        with self._lock:
            if self.link_path and os.path.lexists(self.link_path):
                os.unlink(self.link_path)
            if self._pty is not None:
                self._pty.close()
                self._pty = None

    def _wire_s(self, n_bytes: int) -> float:
        return n_bytes * 10.0 / self.baud_rate if self.wire_timing else 0.0

    def _handle(self, pty: PtyPair, packet: pk.Packet, arrival: float,
                host_baud: float | None = None, earliest: float | None = None) -> None:
        self.received.append(packet)
        self.counters['packets'] += 1
        if packet.instruction in WRITE_INSTRUCTIONS:
            self.counters['write_instructions'] += 1
        if not packet.valid:
            self.counters['bad_checksum'] += 1
        start = max(arrival, self._wire_free_at)
        t = start + self._wire_s(len(packet.raw))
        with self._lock:
            now = time.monotonic()
            heard = []
            if packet.valid:
                heard = list(self.servos.values()) if packet.dxl_id == pk.BROADCAST_ID else \
                    [s for s in self.servos.values() if s.servo_id == packet.dxl_id]
            for servo in self.servos.values():
                # a packet that arrived in time keeps the watchdog quiet, however late the
                # emulator's thread gets to it
                heard_at = min(arrival, earliest or arrival) if servo in heard else None
                self._refresh(servo, now, heard_at=heard_at)
            for servo in heard:
                servo.last_packet_s = arrival
            replies = self._execute(packet)
        for servo, reply in replies:
            delay = servo.value('return_delay_time') * 2e-6 if self.wire_timing else 0.0
            delay += self.extra_delay_s
            t += delay + self._wire_s(len(reply))
            wait = t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            if host_baud is not None:
                reply = reframe(reply, self.line_rate, host_baud)
            try:
                os.write(pty.master_fd, reply)
                self.counters['replies'] += 1
            except OSError:
                return
        self._wire_free_at = t

    # -- physics ---------------------------------------------------------------------------

    def _counts(self, plant_rad: float) -> int:
        counts = round((plant_rad + self.plant_zero_rad) / ct.RAD_PER_COUNT)
        return min(ct.ENCODER_MAX, max(0, counts)) if self.protocol == '1.0' else counts

    def _set_baud_register(self, servo: _Servo) -> float:
        """Set the Baud Rate register for ``baud_rate``; returns the rate the servo's UART
        then really runs at (``baud_rate`` itself if the register cannot express it)."""
        value = ct.baud_value(self.table, self.baud_rate)
        if value is None:
            return float(self.baud_rate)
        servo.set_value('baud_rate', value)
        return ct.baud_of(self.table, value)

    def _bit(self, fault: str) -> int:
        return getattr(ct, FAULTS[fault][0 if self.protocol == '1.0' else 1])

    def _torque_on(self, servo: _Servo) -> bool:
        on = servo.value('torque_enable') == 1
        if self.protocol == '1.0':
            on = on and servo.value('torque_limit') > 0
        return on

    def _watch(self, now: float) -> None:
        """Between packets: fire the bus watchdog of any servo whose time is up."""
        if self.protocol != '2.0':
            return
        with self._lock:
            for servo in self.servos.values():
                if self._watchdog_deadline(servo) is not None:
                    self._refresh(servo, now)

    def _watchdog_deadline(self, servo: _Servo) -> float | None:
        """P2: when the armed watchdog fires if no packet comes (None: not armed/running)."""
        if self.protocol != '2.0' or servo.last_packet_s is None:
            return None
        units = servo.value('bus_watchdog')
        if units <= 0 or not self._torque_on(servo):
            return None
        return servo.last_packet_s + units * self.table['bus_watchdog'].unit

    def _apply_speed_limit(self, servo: _Servo) -> None:
        name = 'moving_speed' if self.protocol == '1.0' else 'profile_velocity'
        count = servo.value(name)
        limit = count * self.table[name].unit if count > 0 else None
        if limit != servo.speed_limit_rad_s:
            servo.speed_limit_rad_s = limit
            self.plant.set_speed_limit(servo.servo_id, limit)

    def _goal_rad(self, servo: _Servo) -> float:
        goal = servo.value('goal_position')
        if self._goals_ignored(servo):
            goal = servo.value('present_position')       # the goal register does nothing
        return goal * ct.RAD_PER_COUNT - self.plant_zero_rad

    def _refresh(self, servo: _Servo, now: float, heard_at: float | None = None) -> None:
        self._apply_speed_limit(servo)
        deadline = self._watchdog_deadline(servo)
        if deadline is not None and (now if heard_at is None else heard_at) >= deadline:
            # silent too long: stop where the shaft was at the deadline and hold there
            stopped = self.plant.update(servo.servo_id, self._goal_rad(servo), True, deadline)
            servo.set_value('goal_position', self._counts(stopped.position_rad))
            servo.set_value('bus_watchdog', -1)
            self.counters['watchdog_fired'] += 1
        goal_rad = self._goal_rad(servo)
        state = self.plant.update(servo.servo_id, goal_rad, self._torque_on(servo), now)
        servo.set_value('present_position', self._counts(state.position_rad))
        servo.set_value('present_velocity', round(state.velocity_rad_s
                                                  / self.table['present_velocity'].unit))
        servo.set_value('present_load', round(state.load_fraction * 1000))
        servo.set_value('present_voltage', round(state.voltage_v * 10))
        servo.set_value('present_temperature', round(state.temperature_c))
        servo.set_value('moving', int(abs(state.velocity_rad_s) > 1e-6))
        servo.set_value('realtime_tick', int((now - self._epoch) * 1000) % 32768)
        conditions = 0
        for fault in servo.injected:
            conditions |= self._bit(fault)
        if state.temperature_c >= servo.value('temperature_limit'):
            conditions |= self._bit('overheating')
        low, high = servo.value('min_voltage_limit'), servo.value('max_voltage_limit')
        if not low <= round(state.voltage_v * 10) <= high:
            conditions |= self._bit('voltage')
        servo.conditions = conditions
        servo.latched |= conditions & servo.value('shutdown')
        if servo.latched:
            if self.protocol == '1.0':
                servo.set_value('torque_limit', 0)
            else:
                servo.set_value('torque_enable', 0)
        if self.protocol == '2.0':
            servo.set_value('hardware_error_status', servo.latched | conditions)

    def _goals_ignored(self, servo: _Servo) -> bool:
        """Wheel (P1) or velocity/PWM/current mode (P2); cheap, it runs on every packet."""
        if self.protocol == '1.0':
            return servo.value('cw_angle_limit') == 0 == servo.value('ccw_angle_limit')
        return servo.value('operating_mode') in _P2_GOALS_IGNORED

    def _recover(self, servo: _Servo) -> None:
        """P1: Torque Limit rewritten; P2: REBOOT. Clears latched errors that have ended."""
        servo.latched &= servo.conditions

    # -- instructions ----------------------------------------------------------------------

    def _execute(self, packet: pk.Packet) -> list[tuple[_Servo, bytes]]:
        if packet.dxl_id == pk.BROADCAST_ID:
            return self._broadcast(packet) if packet.valid else []
        servo = self.servos.get(packet.dxl_id)
        if servo is None:
            return []
        if not packet.valid:
            error = ct.P1_CHECKSUM if self.protocol == '1.0' else ct.P2_CRC
            return self._status(servo, packet.instruction, error)
        inst, params = packet.instruction, packet.params
        if inst == pk.PING:
            extra = b''
            if self.protocol == '2.0':
                extra = bytes(servo.memory[0:2]) + bytes([servo.value('firmware_version')])
            return [(servo, self._status_packet(servo, 0, extra))]
        if inst == pk.READ:
            return self._read(servo, params)
        if inst in (pk.WRITE, pk.REG_WRITE):
            address, data = self._split_write(params)
            if address is None:
                return self._status(servo, inst, self._err('length'))
            if inst == pk.REG_WRITE:
                servo.registered = (address, data)
                servo.set_value(self._registered_name(), 1)
                return self._status(servo, inst, 0)
            return self._status(servo, inst, self._write(servo, address, data))
        if inst == pk.ACTION:
            return self._status(servo, inst, self._action(servo))
        if inst == pk.REBOOT and self.protocol == '2.0':
            reply = self._status(servo, inst, 0)
            self._reboot(servo)
            return reply
        return self._status(servo, inst, self._err('instruction'))

    def _broadcast(self, packet: pk.Packet) -> list[tuple[_Servo, bytes]]:
        inst, p = packet.instruction, packet.params
        two = self.protocol == '2.0'
        if inst == pk.SYNC_WRITE:
            head = 4 if two else 2
            if len(p) < head:
                return []
            address = p[0] | (p[1] << 8) if two else p[0]
            length = p[2] | (p[3] << 8) if two else p[1]
            for i in range(head, len(p) - length, length + 1):
                servo = self.servos.get(p[i])
                if servo is not None:
                    self._write(servo, address, bytes(p[i + 1:i + 1 + length]))
            return []
        if inst == pk.BULK_READ:
            items = ([(p[i], p[i + 1] | (p[i + 2] << 8), p[i + 3] | (p[i + 4] << 8))
                      for i in range(0, len(p) - 4, 5)] if two else
                     [(p[i + 1], p[i + 2], p[i]) for i in range(1, len(p) - 2, 3)])
            return self._chain(items)
        if inst == pk.SYNC_READ and two and len(p) >= 4:
            address, length = p[0] | (p[1] << 8), p[2] | (p[3] << 8)
            return self._chain([(i, address, length) for i in p[4:]])
        if inst == pk.PING and two:
            return [(s, self._status_packet(s, 0, bytes(s.memory[0:2])
                                            + bytes([s.value('firmware_version')])))
                    for _, s in sorted(self.servos.items())]
        if inst == pk.WRITE:
            address, data = self._split_write(p)
            if address is not None:
                for servo in self.servos.values():
                    self._write(servo, address, data)
        elif inst == pk.ACTION:
            for servo in self.servos.values():
                self._action(servo)
        return []

    def _chain(self, items: list[tuple[int, int, int]]) -> list[tuple[_Servo, bytes]]:
        """Group read: servos answer in order; one that is absent stops the chain."""
        replies = []
        for dxl_id, address, length in items:
            servo = self.servos.get(dxl_id)
            if servo is None or self._level(servo) < 1:
                break
            if address + length > self.table.memory_size:
                replies.append((servo, self._status_packet(servo, self._err('range'))))
            else:
                replies.append((servo, self._status_packet(servo, 0,
                                                           servo.read(address, length))))
        return replies

    def _read(self, servo: _Servo, params: bytes) -> list[tuple[_Servo, bytes]]:
        two = self.protocol == '2.0'
        if len(params) != (4 if two else 2):
            return self._status(servo, pk.READ, self._err('length'))
        address = params[0] | (params[1] << 8) if two else params[0]
        length = params[2] | (params[3] << 8) if two else params[1]
        if address + length > self.table.memory_size:
            return self._status(servo, pk.READ, self._err('range'))
        if self._level(servo) < 1:
            return []
        return [(servo, self._status_packet(servo, 0, servo.read(address, length)))]

    def _split_write(self, params: bytes) -> tuple[int | None, bytes]:
        head = 2 if self.protocol == '2.0' else 1
        if len(params) <= head:
            return None, b''
        address = params[0] | (params[1] << 8) if head == 2 else params[0]
        return address, bytes(params[head:])

    def _write(self, servo: _Servo, address: int, data: bytes) -> int:
        """Validate then store ``data`` at ``address``; returns the status error."""
        table, two = self.table, self.protocol == '2.0'
        end = address + len(data)
        if end > table.memory_size:
            return self._err('range')
        if servo.resolve(address) != address:           # P2 indirect data: raw bytes
            for offset, byte in enumerate(data):
                servo.memory[servo.resolve(address + offset)] = byte
            return 0
        changes = []
        for name, reg in table.registers.items():
            if reg.address + reg.size <= address or reg.address >= end:
                continue
            if reg.address < address or reg.address + reg.size > end:
                if two:
                    return ct.P2_DATA_LENGTH
                continue                                  # P1: bytes of a partial item
            if not reg.writable:
                return self._err('access')
            if two and servo.value('torque_enable') and (
                    reg.address < table.eeprom_end or name.startswith('indirect_address')):
                return ct.P2_ACCESS   # EEPROM, and (assumed) indirect slots, need torque off
            raw = int.from_bytes(data[reg.address - address:reg.address - address + reg.size],
                                 'little')
            if not reg.in_range(raw):
                return self._err('range')
            if name == 'goal_position' and not self._goal_allowed(servo, reg.to_count(raw)):
                return ct.P1_ANGLE_LIMIT if not two else ct.P2_DATA_LIMIT
            if two and name in _GOALS and servo.value('bus_watchdog') < 0:
                return ct.P2_DATA_RANGE       # the watchdog fired: goals read-only until 0
            if name == 'torque_enable' and two and raw and servo.latched:
                return ct.P2_RESULT_FAIL
            changes.append((name, reg, raw))
        for name, reg, raw in changes:
            servo.put(reg, raw)
            if name == 'torque_limit' and raw > 0:
                self._recover(servo)
            if name == 'id' and raw != servo.servo_id and raw not in self.servos:
                del self.servos[servo.servo_id]
                servo.servo_id = raw
                self.servos[raw] = servo
        return 0

    def _goal_allowed(self, servo: _Servo, count: int) -> bool:
        if self.protocol == '1.0':
            cw, ccw = servo.value('cw_angle_limit'), servo.value('ccw_angle_limit')
            if cw == ccw == 0 or cw == ccw == 4095:   # wheel / multi-turn mode
                return True
            return cw <= count <= ccw
        if servo.value('operating_mode') != 3:
            return True
        return servo.value('min_position_limit') <= count <= servo.value('max_position_limit')

    def _registered_name(self) -> str:
        return 'registered' if self.protocol == '1.0' else 'registered_instruction'

    def _action(self, servo: _Servo) -> int:
        if servo.registered is None:
            return self._err('instruction')
        address, data = servo.registered
        servo.registered = None
        servo.set_value(self._registered_name(), 0)
        return self._write(servo, address, data)

    def _reboot(self, servo: _Servo) -> None:
        """P2 REBOOT: RAM back to factory values, EEPROM kept, ended errors cleared."""
        for reg in self.table.registers.values():
            if reg.address >= self.table.eeprom_end and reg.default is not None:
                servo.put(reg, reg.default)
        servo.registered = None
        self._recover(servo)
        servo.set_value('goal_position', servo.value('present_position'))
        servo.set_value('hardware_error_status', servo.latched | servo.conditions)

    # -- status packets -------------------------------------------------------------------

    def _err(self, kind: str) -> int:
        if self.protocol == '1.0':
            return {'instruction': ct.P1_INSTRUCTION, 'range': ct.P1_RANGE,
                    'access': ct.P1_RANGE, 'length': ct.P1_RANGE}[kind]
        return {'instruction': ct.P2_INSTRUCTION, 'range': ct.P2_DATA_RANGE,
                'access': ct.P2_ACCESS, 'length': ct.P2_DATA_LENGTH}[kind]

    def _level(self, servo: _Servo) -> int:
        return servo.value('status_return_level')

    def _status(self, servo: _Servo, inst: int, error: int) -> list[tuple[_Servo, bytes]]:
        """A status reply if the status return level asks for one."""
        needed = 0 if inst == pk.PING else 1 if inst == pk.READ else 2
        if self._level(servo) < needed:
            return []
        return [(servo, self._status_packet(servo, error))]

    def _status_packet(self, servo: _Servo, error: int, params: bytes = b'') -> bytes:
        if self.protocol == '1.0':
            error |= (servo.conditions | servo.latched) & sum(ct.P1_HARDWARE_ERRORS)
            return pk.encode1(servo.servo_id, error, params)
        if servo.latched or servo.conditions:
            error |= ct.P2_ALERT
        return pk.status2(servo.servo_id, error, params)

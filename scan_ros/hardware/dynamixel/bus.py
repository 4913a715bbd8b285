"""The real servo bus: MX-28 servos through dynamixel_sdk, Protocol 1.0 or 2.0.

Works with dynamixel_sdk 4.0.3 (apt's ros-jazzy-dynamixel-sdk on the bench) and 4.1.0 (the
PyPI pin of the development environment); ``dev.sh test`` runs the driver tests against both.

One cycle is one GroupSyncWrite of goal positions and one group read of every servo's
state: a BULK_READ on Protocol 1.0 (the contiguous block torque_enable..moving, plus the
status packet's error byte, which carries P1's hardware errors), a GroupSyncRead on
Protocol 2.0 (16 bytes of indirect data that the bus maps at open to torque enable,
hardware error status, moving, load, velocity, position, voltage and temperature).

At open (and after a P2 REBOOT) the bus also sets what the servos enforce by themselves:
the speed limit :meth:`~DynamixelBus.set_speed_limit` was given (P1 Moving Speed, P2 Profile
Velocity) and, on Protocol 2.0, the Bus Watchdog (``bus_watchdog_s``): a servo that hears no
instruction packet for that long stops and holds where it is, so a killed process or a
pulled USB cable cannot leave it running toward its last goal. A servo whose watchdog has
fired takes no goal until the watchdog is cleared; the bus checks for that whenever it was
silent for half the watchdog time (the process stalled or was stopped), clears it, sets the
goal to where the servo stopped and arms it again (``ServoState.watchdog_tripped``).
Protocol 1.0 firmware has no watchdog: see docs/interfaces.md (servo_node) for what that
means on the bench.

All addresses come from :mod:`.control_table`.
"""

from __future__ import annotations

import logging
import os
import select
import termios
import time
from collections.abc import Callable
from pathlib import Path

import serial
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import servo_modes
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.interfaces import (
    CommunicationError,
    DeviceError,
    PortLostError,
    ServoBus,
    ServoState,
)

_PORT_ERRORS = (serial.SerialException, OSError, termios.error)
REBOOT_WAIT_S = 0.5     # an MX-28(2.0) answers again well within this after a REBOOT
READ_WAIT_S = 0.0005    # longest sleep in a read that has no bytes yet
PING_ATTEMPTS = 3       # pings per servo at open before it counts as absent
WATCHDOG_CHECK_FRACTION = 0.5   # silent for this fraction of the watchdog: check for trips


class WaitingPortHandler(PortHandler):
    """dynamixel_sdk's PortHandler, but a read with nothing to read sleeps in select()
    (up to READ_WAIT_S) instead of returning at once, and every instruction starts on an
    empty receive buffer.

    The SDK's rxPacket calls readPort in a loop until the status packet is complete, so with
    the stock handler it spins a CPU core (and holds the GIL) for the whole reply time. Here
    it waits for the bytes in the kernel and wakes the moment they arrive; packet handling,
    timeouts and results are the SDK's own.

    Both packet handlers call ``clearPort`` before they send an instruction. dynamixel_sdk
    4.1.0 discards the received bytes there; 4.0.3 only flushes the output, so a status
    packet that came after the SDK had given up on it stays in the buffer and every later
    reply is read out of step. Discarding them here gives both versions 4.1.0's behaviour.
    """

    def clearPort(self):
        self.ser.reset_input_buffer()

    def readPort(self, length):
        data = self.ser.read(length)
        if not data:
            select.select([self.ser.fileno()], [], [], READ_WAIT_S)
            data = self.ser.read(length)
        return data


def ftdi_latency_ms(port: str, sysfs_root: str | os.PathLike = '/sys') -> int | None:
    """The FTDI latency timer of ``port`` [ms]; None when it is not an FTDI usb-serial port."""
    tty = os.path.basename(os.path.realpath(port))
    timer = Path(sysfs_root) / 'bus' / 'usb-serial' / 'devices' / tty / 'latency_timer'
    try:
        return int(timer.read_text().strip())
    except (OSError, ValueError):
        return None


def ftdi_latency_warning(port: str, sysfs_root: str | os.PathLike = '/sys') -> str | None:
    """A warning with the fix when ``port`` is an FTDI adapter whose latency timer is > 1 ms.

    The FTDI driver holds received bytes for up to ``latency_timer`` ms (16 by default), so
    every status packet arrives that late and the loop cannot pass ~30-60 Hz.
    """
    tty = os.path.basename(os.path.realpath(port))
    latency_ms = ftdi_latency_ms(port, sysfs_root)
    if latency_ms is None or latency_ms <= 1:
        return None   # not an FTDI usb-serial device (or no sysfs), or already fast
    return (f'{port}: FTDI latency timer of {tty} is {latency_ms} ms, which delays every '
            f'status packet; fix: echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/'
            'latency_timer (or a udev rule ATTR{latency_timer}="1")')


class Protocol1BulkRead:
    """BULK_READ on Protocol 1.0 without dynamixel_sdk's GroupBulkRead.

    In dynamixel_sdk 3.8.2 to 4.1.0 ``GroupBulkRead.txPacket`` passes a ``fast_option``
    argument that ``Protocol1PacketHandler.bulkReadTx`` does not take, so every P1 bulk read
    raises TypeError. This sends the same instruction through the packet handler's own
    ``bulkReadTx(port, param, param_length)`` and collects each status packet with
    ``readRx``, keeping each servo's error byte (which GroupBulkRead would drop).
    """

    def __init__(self, port: PortHandler, handler, items: list[tuple[int, int, int]]) -> None:
        self.port, self.handler = port, handler
        self.items = list(items)                    # (id, start address, length)
        self.param = [b for dxl_id, address, length in self.items
                      for b in (length, dxl_id, address)]

    def txrx(self) -> dict[int, tuple[bytes, int]]:
        """Send the BULK_READ; returns {id: (data, status error byte)}."""
        result = self.handler.bulkReadTx(self.port, self.param, len(self.param))
        if result != COMM_SUCCESS:
            raise CommunicationError(f'bulk read not sent: '
                                     f'{self.handler.getTxRxResult(result)}')
        out = {}
        for dxl_id, _, length in self.items:
            data, result, error = self.handler.readRx(self.port, dxl_id, length)
            if result != COMM_SUCCESS:
                self.port.is_using = False
                raise CommunicationError(f'servo {dxl_id} bulk read: '
                                         f'{self.handler.getTxRxResult(result)}')
            if len(data) != length:
                raise CommunicationError(f'servo {dxl_id} bulk read: {len(data)} bytes '
                                         f'instead of {length}')
            out[dxl_id] = (bytes(data), error)
        return out


class DynamixelBus(ServoBus):
    """MX-28 servos on one serial port (see :class:`DynamixelConfig`).

    ``travel_rad`` is servo_node's goal range (position_min_rad, position_max_rad), or a
    callable returning it (read at every open): open() then also refuses servos whose own
    limits are narrower (see :mod:`.servo_modes`).
    """

    def __init__(self, config: DynamixelConfig, sysfs_root: str | os.PathLike = '/sys',
                 logger: logging.Logger | None = None,
                 travel_rad: tuple[float, float] | Callable[[], tuple[float, float]]
                 | None = None) -> None:
        config.check()
        self.config = config
        self.travel_rad = travel_rad
        self.setups: dict[int, servo_modes.ServoSetup] = {}   # mode and limits read at open
        self.table = ct.table_for(config.protocol)
        self.sysfs_root = sysfs_root
        self.log = logger or logging.getLogger(__name__)
        self.warnings: list[str] = []          # open-time warnings, for diagnostics
        self._port: PortHandler | None = None
        self._handler = None
        self._sync_write: GroupSyncWrite | None = None
        self._reader = None
        self._block = ct.state_block(self.table)
        self._zero = dict(zip(config.servo_ids, config.zero_offsets_rad, strict=True))
        self._sign = dict(zip(config.servo_ids, config.directions, strict=True))
        self._speed_limit_rad_s = 0.0
        self._last_packet_s: float | None = None   # when the last instruction was sent
        self.watchdog_trips = 0

    @property
    def watchdog_units(self) -> int:
        """Bus Watchdog register value written at open (20 ms units; 0 = off or P1)."""
        if self.table.protocol != '2.0' or self.config.bus_watchdog_s <= 0:
            return 0
        unit = self.table['bus_watchdog'].unit
        return min(127, max(1, round(self.config.bus_watchdog_s / unit)))

    @property
    def watchdog_description(self) -> str:
        """For diagnostics: what stops the servos when this PC stops talking."""
        if self.table.protocol != '2.0':
            return 'none (Protocol 1.0 firmware has no bus watchdog)'
        units = self.watchdog_units
        if not units:
            return 'off'
        return f'{units * self.table["bus_watchdog"].unit:.2f} s'

    # -- ServoBus ---------------------------------------------------------------------------

    @property
    def servo_ids(self) -> list[int]:
        return list(self.config.servo_ids)

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        self.close()
        cfg = self.config
        if not os.path.exists(cfg.port):
            raise PortLostError(f'{cfg.port}: no such port (adapter unplugged?)')
        port = WaitingPortHandler(cfg.port)
        try:
            if not port.setBaudRate(cfg.baud_rate):
                raise DeviceError(f'{cfg.port}: cannot set {cfg.baud_rate} bit/s')
        except _PORT_ERRORS as exc:
            raise PortLostError(f'{cfg.port}: cannot open ({_reason(exc)})') from None
        self._port, self._handler = port, PacketHandler(float(cfg.protocol))
        try:
            self.warnings = []
            warning = ftdi_latency_warning(cfg.port, self.sysfs_root)
            if warning:
                self.warnings.append(warning)
                self.log.warning(warning)
            for dxl_id in cfg.servo_ids:
                self._check_model(dxl_id)
            self._check_modes()           # before anything is written to a servo
            for dxl_id in cfg.servo_ids:
                self._configure(dxl_id)
                if self._arm_watchdog(dxl_id):
                    self.log.warning('%s: servo %d: its bus watchdog had stopped it (the '
                                     'last controller went silent); cleared, holding where '
                                     'it stopped', cfg.port, dxl_id)
                self._write_speed_limit(dxl_id)
            goal = self.table[self.table.goal_register]
            self._sync_write = GroupSyncWrite(port, self._handler, goal.address, goal.size)
            start, length = self._block
            if self.table.protocol == '1.0':
                self._reader = Protocol1BulkRead(port, self._handler,
                                                 [(i, start, length) for i in cfg.servo_ids])
            else:
                self._reader = GroupSyncRead(port, self._handler, start, length)
                for dxl_id in cfg.servo_ids:
                    self._reader.addParam(dxl_id)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        port, self._port = self._port, None
        self._sync_write = self._reader = None
        if port is not None:
            try:
                port.closePort()
            except Exception:  # noqa: BLE001 - the port may already be gone
                pass

    def set_speed_limit(self, speed_rad_s: float) -> None:
        """P1 Moving Speed / P2 Profile Velocity of every servo (0: no limit); kept for the
        next open and P2 reboot."""
        self._speed_limit_rad_s = max(0.0, float(speed_rad_s))
        if self._port is not None:
            for dxl_id in self.config.servo_ids:
                self._write_speed_limit(dxl_id)

    def set_torque(self, enabled: bool, servo_ids: list[int] | None = None) -> None:
        for dxl_id in servo_ids if servo_ids is not None else self.config.servo_ids:
            self._write(dxl_id, 'torque_enable', int(enabled))

    def write_goal_positions(self, goals_rad: dict[int, float]) -> None:
        if not goals_rad:
            return
        port, writer = self._need_open(), self._sync_write
        goal = self.table[self.table.goal_register]
        low, high = 0, ct.ENCODER_MAX  # joint mode (P1) / position mode (P2)
        writer.clearParam()
        for dxl_id, rad in goals_rad.items():
            count = round((self._sign[dxl_id] * rad + self._zero[dxl_id]) / goal.unit)
            raw = goal.to_raw(min(high, max(low, count)))
            writer.addParam(dxl_id, list(raw.to_bytes(goal.size, 'little')))
        result = self._sdk(writer.txPacket)
        if result != COMM_SUCCESS:
            port.is_using = False
            raise CommunicationError(f'{self.config.port}: goal sync write failed: '
                                     f'{self._handler.getTxRxResult(result)}')

    def read_states(self) -> dict[int, ServoState]:
        self._need_open()
        start, _ = self._block
        if self.table.protocol == '1.0':
            replies = self._sdk(self._reader.txrx)
            return {i: self._decode_p1(i, data, error, start) for i, (data, error)
                    in replies.items()}
        silent_s = self._silent_s()
        result = self._sdk(self._reader.txRxPacket)
        if result != COMM_SUCCESS:
            self._port.is_using = False
            raise CommunicationError(f'{self.config.port}: sync read failed: '
                                     f'{self._handler.getTxRxResult(result)}')
        states = {i: self._decode_p2(i) for i in self.config.servo_ids}
        units = self.watchdog_units
        if units and silent_s > WATCHDOG_CHECK_FRACTION * units * \
                self.table['bus_watchdog'].unit:
            for dxl_id, state in states.items():
                if self._arm_watchdog(dxl_id):
                    state.watchdog_tripped = True
                    self.watchdog_trips += 1
        return states

    def clear_error(self, servo_id: int) -> None:
        """P1: write Torque Limit back to Max Torque; P2: REBOOT, then map the state again."""
        if self.table.protocol == '1.0':
            self._write(servo_id, 'torque_limit', self._read(servo_id, 'max_torque'))
            return
        result, error = self._sdk(self._handler.reboot, self._need_open(), servo_id)
        self._check(servo_id, 'reboot', result, error)
        deadline = time.monotonic() + REBOOT_WAIT_S
        while True:
            _, result, _ = self._sdk(self._handler.ping, self._port, servo_id)
            if result == COMM_SUCCESS or time.monotonic() > deadline:
                break
        self._configure(servo_id)
        self._arm_watchdog(servo_id)        # the reboot reset RAM: watchdog and speed limit
        self._write_speed_limit(servo_id)

    # -- helpers -------------------------------------------------------------------------------

    def _need_open(self) -> PortHandler:
        if self._port is None:
            raise PortLostError(f'{self.config.port}: bus is not open')
        return self._port

    def _sdk(self, fn, *args):
        """Call into the SDK; a vanished port becomes PortLostError (and closes the bus).

        A status packet that arrives after the SDK gave up on it is taken for the reply to
        the next instruction; the SDK then indexes past its end (IndexError): that is a
        corrupt reply, a CommunicationError, not a bug here.
        """
        self._last_packet_s = time.monotonic()
        try:
            return fn(*args)
        except _PORT_ERRORS as exc:
            self.close()
            raise PortLostError(f'{self.config.port}: port lost ({_reason(exc)})') from None
        except IndexError:
            if self._port is not None:
                self._port.is_using = False
            raise CommunicationError(f'{self.config.port}: malformed or mismatched status '
                                     'packet') from None

    def _silent_s(self) -> float:
        """Seconds since the last instruction went out (0 before the first)."""
        if self._last_packet_s is None:
            return 0.0
        return time.monotonic() - self._last_packet_s

    def _arm_watchdog(self, dxl_id: int) -> bool:
        """P2: set the Bus Watchdog to ``bus_watchdog_s``; returns whether it had fired.

        A fired watchdog (-1) makes the goal registers read-only: clear it (0), set the goal
        to where the servo stopped (so it does not resume an old goal), then arm it again.
        """
        if self.table.protocol != '2.0':
            return False
        units, fired = self.watchdog_units, False
        present = self._read(dxl_id, 'bus_watchdog')
        if present < 0:
            fired = True
            self._write(dxl_id, 'bus_watchdog', 0)
            self._write(dxl_id, 'goal_position', self._read(dxl_id, 'present_position'))
            present = 0
        if present != units:
            self._write(dxl_id, 'bus_watchdog', units)
        return fired

    def _write_speed_limit(self, dxl_id: int) -> None:
        """The servo's own speed limit toward its goal (0 = none): P1 Moving Speed (0 =
        full speed), P2 Profile Velocity (0 = no profile), at most P2's Velocity Limit."""
        name = 'moving_speed' if self.table.protocol == '1.0' else 'profile_velocity'
        reg = self.table[name]
        count = 0
        if self._speed_limit_rad_s > 0:
            count = min(reg.high, max(1, round(self._speed_limit_rad_s / reg.unit)))
            if self.table.protocol == '1.0':
                count = min(count, 1023)           # joint mode: 1..1023 (1023 = 117 rpm)
            else:
                count = min(count, self._read(dxl_id, 'velocity_limit'))
        if self._read(dxl_id, name) != count:       # written only where it differs
            self._write(dxl_id, name, count)

    def _check(self, dxl_id: int, what: str, result: int, error: int) -> None:
        if result != COMM_SUCCESS:
            if self._port is not None:
                self._port.is_using = False
            raise CommunicationError(f'{self.config.port}: servo {dxl_id} {what}: '
                                     f'{self._handler.getTxRxResult(result)}')
        words = self.table.status_error_words(error)
        if self.table.protocol == '2.0':
            words = [w for w in words if not w.startswith('alert')]
        else:
            words = [w for w in words if w not in self.table.hardware_errors.values()]
        if words:
            raise CommunicationError(f'{self.config.port}: servo {dxl_id} {what} refused: '
                                     f'{", ".join(words)}')

    def _check_length(self, dxl_id: int, what: str, data, length: int) -> None:
        if len(data) != length:
            raise CommunicationError(f'{self.config.port}: servo {dxl_id} {what}: '
                                     f'{len(data)} bytes instead of {length}')

    def _read(self, dxl_id: int, name: str) -> int:
        reg = self.table[name]
        data, result, error = self._sdk(self._handler.readTxRx, self._need_open(), dxl_id,
                                        reg.address, reg.size)
        self._check(dxl_id, f'read {name}', result, error)
        self._check_length(dxl_id, name, data, reg.size)
        return reg.to_count(int.from_bytes(bytes(data), 'little'))

    def _write(self, dxl_id: int, name: str, count: int) -> None:
        reg = self.table[name]
        data = list(reg.to_raw(count).to_bytes(reg.size, 'little'))
        result, error = self._sdk(self._handler.writeTxRx, self._need_open(), dxl_id,
                                  reg.address, reg.size, data)
        self._check(dxl_id, f'write {name}', result, error)

    def _check_model(self, dxl_id: int) -> None:
        for _ in range(PING_ATTEMPTS):    # a packet can be lost right after the port opens
            model, result, error = self._sdk(self._handler.ping, self._port, dxl_id)
            if result == COMM_SUCCESS:
                break
            self._port.is_using = False
        if result != COMM_SUCCESS:
            self._port.is_using = False
            raise CommunicationError(
                f'{self.config.port}: servo {dxl_id} does not answer at {self.config.baud_rate}'
                f' bit/s on protocol {self.table.protocol} '
                f'({self._handler.getTxRxResult(result)})')
        if model != self.table.model_number:
            raise DeviceError(f'{self.config.port}: servo {dxl_id} is model {model}, expected '
                              f'{self.table.model_number} (MX-28 on protocol '
                              f'{self.table.protocol})')

    def _check_modes(self) -> None:
        """Refuse (ServoModeError) servos in which goal positions would not act over the
        travel: wheel/multi-turn (P1), velocity/PWM/extended (P2), limits narrower than the
        travel. Such a servo's torque is switched off (RAM); EEPROM is never written."""
        names = servo_modes.SETUP_REGISTERS[self.table.protocol]
        start, length = ct.span(self.table, names)
        problems = []
        for dxl_id in self.config.servo_ids:
            data, result, error = self._sdk(self._handler.readTxRx, self._port, dxl_id,
                                            start, length)
            self._check(dxl_id, 'read mode and limits', result, error)
            self._check_length(dxl_id, 'mode and limits', data, length)
            setup = servo_modes.decode_setup(self.table,
                                             ct.decode_block(self.table, bytes(data), start))
            self.setups[dxl_id] = setup
            travel = None
            if self.travel_rad is not None:
                lo, hi = self.travel_rad() if callable(self.travel_rad) else self.travel_rad
                travel = servo_modes.Travel(lo, hi, self._zero[dxl_id], self._sign[dxl_id])
            found = servo_modes.setup_problems(dxl_id, self.table, setup, travel)
            if found and self._read(dxl_id, 'torque_enable'):
                self._write(dxl_id, 'torque_enable', 0)
                self.log.warning('%s: servo %d: torque switched off (%s)', self.config.port,
                                 dxl_id, setup.mode)
            problems += found
        if problems:
            raise servo_modes.ServoModeError(f'{self.config.port}: {"; ".join(problems)}; '
                                             'torque stays off')

    def _configure(self, dxl_id: int) -> None:
        """Return delay and (P2) the indirect map; written only where they differ, since
        both need torque off on P2 and switching torque off drops a held cable."""
        delay = round(self.config.return_delay_s / self.table['return_delay_time'].unit)
        need = []
        if self._read(dxl_id, 'return_delay_time') != delay:
            need.append(('return_delay_time', delay))
        if self.table.protocol == '2.0':
            wanted = [reg_address + k
                      for name, _, size in ct.indirect_layout(self.table)
                      for reg_address in [self.table[name].address] for k in range(size)]
            first = self.table['indirect_address_1']
            data, result, error = self._sdk(self._handler.readTxRx, self._port, dxl_id,
                                            first.address, 2 * len(wanted))
            self._check(dxl_id, 'read indirect addresses', result, error)
            self._check_length(dxl_id, 'indirect addresses', data, 2 * len(wanted))
            present = [data[2 * k] | (data[2 * k + 1] << 8) for k in range(len(wanted))]
            if present != wanted:
                need.append(('indirect', wanted))
        if not need:
            return
        if self.table.protocol == '2.0' and self._read(dxl_id, 'torque_enable'):
            self.log.warning('%s: servo %d: torque off to write its settings',
                             self.config.port, dxl_id)
            self._write(dxl_id, 'torque_enable', 0)
        for name, value in need:
            if name != 'indirect':
                self._write(dxl_id, name, value)
                continue
            data = [b for address in value for b in (address & 0xFF, address >> 8)]
            result, error = self._sdk(self._handler.writeTxRx, self._port, dxl_id,
                                      self.table['indirect_address_1'].address, len(data), data)
            self._check(dxl_id, 'write indirect addresses', result, error)

    def _to_state(self, dxl_id: int, counts: dict[str, int], error_bits: int) -> ServoState:
        t, sign = self.table, self._sign[dxl_id]
        position = sign * (counts['present_position'] * t['present_position'].unit
                           - self._zero[dxl_id])
        return ServoState(
            servo_id=dxl_id, position_rad=position,
            velocity_rad_s=sign * counts['present_velocity'] * t['present_velocity'].unit,
            load_fraction=sign * counts['present_load'] * t['present_load'].unit,
            voltage_v=counts['present_voltage'] * t['present_voltage'].unit,
            temperature_c=counts['present_temperature'] * t['present_temperature'].unit,
            hardware_error=error_bits, errors=t.hardware_error_words(error_bits),
            torque_enabled=counts['torque_enable'] == 1 and counts.get('torque_limit', 1) > 0,
            moving=counts['moving'] != 0)

    def _decode_p1(self, dxl_id: int, data: bytes, error: int, start: int) -> ServoState:
        counts = {}
        for name in self.table.state_registers:
            reg = self.table[name]
            offset = reg.address - start
            counts[name] = reg.to_count(int.from_bytes(data[offset:offset + reg.size], 'little'))
        return self._to_state(dxl_id, counts, error & sum(self.table.hardware_errors))

    def _decode_p2(self, dxl_id: int) -> ServoState:
        counts = {}
        start, length = self._block
        self._check_length(dxl_id, 'sync read', self._reader.data_dict.get(dxl_id, []), length)
        for name, slot, size in ct.indirect_layout(self.table):
            address = start + slot - 1
            if not self._reader.isAvailable(dxl_id, address, size):
                raise CommunicationError(f'{self.config.port}: servo {dxl_id}: no data in '
                                         'the sync read reply')
            raw = self._reader.getData(dxl_id, address, size)
            counts[name] = self.table[name].to_count(raw)
        return self._to_state(dxl_id, counts, counts['hardware_error_status'])


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__

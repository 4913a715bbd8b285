"""Find the Dynamixel servos on a port: every baud rate and protocol, read-only (servo_scan).

For each (baud rate, protocol) pass the scanner sweeps the ids with PINGs, then confirms
every id that answered and reads what it reports, all through dynamixel_sdk. It sends only
PING and READ instructions: nothing is ever written to a servo.

The sweep does not use the SDK's ``ping``/``broadcastPing`` as they are, for three reasons:

* Protocol 1.0 ``ping()`` also READs the model number, so a servo whose Status Return Level
  is 0 (it then answers PING only) would count as absent; and its timeout is
  2 x LATENCY_TIMER + 2 ms = 34 ms per id, ~9 s for 8 baud rates x 32 ids.
* Protocol 2.0 ``broadcastPing()`` always waits for all 252 ids (3 ms each + 16 ms).
* ``txPacket`` flushes the input before sending, so a reply that reaches the PC late (USB
  adapter latency, a busy machine) is thrown away and the servo is missed.

So a sweep sends the SDK's own PING packets (``txPacket``) with the input flush suspended
and collects every status packet that arrives, from any id, into one buffer. The wait per
PING only has to keep the next PING off the wire until the reply is over: the time the two
packets take at this baud, plus the longest return delay a servo can have (254 x 2 us),
plus :data:`TURNAROUND_S` for the adapter. A reply delivered later is still found, since it
carries its id; after the last PING of a pass the scanner listens for :meth:`settle_s`
more. Each id found is then confirmed by the SDK's own PING (P2) or PING packet and READ
(P1) with the SDK's timeouts.

Two servos with the same id answer the same PING at the same moment; their replies collide
or, being identical, look like one: a scan cannot tell them apart.
"""

from __future__ import annotations

import os
import termios
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import serial
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, port_handler
from dynamixel_sdk import protocol1_packet_handler as sdk1
from dynamixel_sdk import protocol2_packet_handler as sdk2
from dynamixel_sdk.robotis_def import BROADCAST_ID, INST_PING

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import packets as pk
from scan_ros.hardware.dynamixel import servo_modes
from scan_ros.hardware.dynamixel.bus import PING_ATTEMPTS, WaitingPortHandler, ftdi_latency_ms
from scan_ros.hardware.dynamixel.config import SDK_BAUD_RATES
from scan_ros.hardware.interfaces import DeviceError

# The rates each MX-28 firmware offers that dynamixel_sdk can set, most likely first
# (1 Mbit/s, then the factory 57 600). Not reachable through the SDK: P1 200 k, 250 k, 400 k
# and 2.25 M; P2 4.5 M.
BAUD_ORDER = (1000000, 57600, 115200, 9600, 19200, 500000, 2000000, 2500000, 3000000,
              4000000)
PROTOCOL_BAUDS = {'1.0': (1000000, 57600, 115200, 9600, 19200, 500000, 2500000, 3000000),
                  '2.0': (1000000, 57600, 115200, 9600, 2000000, 3000000, 4000000)}
UNREACHABLE_BAUDS = {'1.0': (200000, 250000, 400000, 2250000), '2.0': (4500000,)}
PROTOCOLS = ('1.0', '2.0')
MAX_ID = {'1.0': 253, '2.0': 252}
DEFAULT_IDS = (0, 31)

MAX_RETURN_DELAY_S = 254 * 2e-6     # the Return Delay Time register's largest value
TURNAROUND_S = 0.002                # USB frame (1 ms) and adapter direction switch, doubled
P2_BROADCAST_SLOT_S = 0.003         # per id, as dynamixel_sdk's broadcastPing allows
SETTLE_EXTRA_S = 0.02
P1_PING_BYTES = P1_STATUS_BYTES = 6
P2_PING_BYTES, P2_PING_STATUS_BYTES = 10, 14

# Model numbers of common Dynamixels (ROBOTIS e-Manual), to name what answered.
MODEL_NAMES = {12: 'AX-12A', 18: 'AX-18A', 300: 'AX-12W', 10: 'RX-10', 24: 'RX-24F',
               28: 'RX-28', 64: 'RX-64', 107: 'EX-106', 360: 'MX-12W', 29: 'MX-28',
               30: 'MX-28(2.0)', 310: 'MX-64', 311: 'MX-64(2.0)', 320: 'MX-106',
               321: 'MX-106(2.0)', 350: 'XL-320', 1060: 'XL430-W250', 1090: '2XL430-W250',
               1070: 'XC430-W150', 1080: 'XC430-W240', 1030: 'XM430-W210',
               1020: 'XM430-W350', 1010: 'XH430-W210', 1000: 'XH430-W350',
               1130: 'XM540-W150', 1120: 'XM540-W270'}
TABLES_BY_MODEL = {t.model_number: t for t in ct.TABLES.values()}
DETAIL_REGISTERS = ('model_number', 'firmware_version', 'id', 'baud_rate',
                    'return_delay_time', 'status_return_level', 'torque_enable',
                    'present_position', 'present_voltage', 'present_temperature')
P1_GENERIC_HEAD = 3                 # model number (0-1) and firmware (2) on every P1 model
SERVO_NODE_STATUS_LEVEL = 2         # servo_node confirms its writes: every packet answered


class PortOpenError(DeviceError):
    """The port does not exist or cannot be opened (one line)."""


@dataclass
class FoundServo:
    """One servo that answered, with what it reports (None: it would not say)."""

    protocol: str
    baud: int
    servo_id: int
    model: int | None = None
    firmware: int | None = None
    mode: str | None = None
    limits_rad: tuple[float, float] | None = None
    torque: bool | None = None
    position_rad: float | None = None       # raw shaft angle, count x 2 pi / 4096
    temperature_c: float | None = None
    voltage_v: float | None = None
    status_return_level: int | None = None
    errors: list[str] = field(default_factory=list)     # hardware errors in words
    warnings: list[str] = field(default_factory=list)   # what servo_node would refuse

    @property
    def model_name(self) -> str | None:
        if self.model is None:
            return None
        return MODEL_NAMES.get(self.model, f'unknown model {self.model}')

    @property
    def usable(self) -> bool:
        """An MX-28 on the firmware servo_node drives for this protocol."""
        return self.model == ct.table_for(self.protocol).model_number


@dataclass
class ScanResult:
    port: str
    servos: list[FoundServo]
    bauds: list[int]
    protocols: list[str]
    ids: tuple[int, int]
    seconds: float
    notes: list[str] = field(default_factory=list)


class ScanPortHandler(WaitingPortHandler):
    """The bus's port handler; while ``keep_input`` is set, the SDK's pre-send flush is
    skipped so replies that arrive late stay in the buffer."""

    keep_input = False

    def clearPort(self):
        if not self.keep_input:
            super().clearPort()


def wire_s(n_bytes: int, baud: int) -> float:
    """Time ``n_bytes`` take on the line at ``baud`` (8N1: 10 bits a byte)."""
    return n_bytes * 10.0 / baud


def p1_ping_window_s(baud: int) -> float:
    """How long a P1 PING keeps the line: the PING, the longest return delay, the reply."""
    return wire_s(P1_PING_BYTES + P1_STATUS_BYTES, baud) + MAX_RETURN_DELAY_S + TURNAROUND_S


def p2_broadcast_window_s(baud: int, last_id: int) -> float:
    """How long a P2 broadcast PING keeps the line for ids 0..last_id."""
    answers = last_id + 1
    return (wire_s(P2_PING_BYTES, baud) + answers * (wire_s(P2_PING_STATUS_BYTES, baud)
                                                     + P2_BROADCAST_SLOT_S) + TURNAROUND_S)


def scan_plan(protocols: list[str] | tuple[str, ...], bauds: list[int] | None
              ) -> list[tuple[int, str]]:
    """(baud, protocol) passes in order: each baud once, both protocols at it."""
    order = list(bauds) if bauds else [b for b in BAUD_ORDER
                                       if any(b in PROTOCOL_BAUDS[p] for p in protocols)]
    return [(baud, p) for baud in order for p in PROTOCOLS
            if p in protocols and (bauds or baud in PROTOCOL_BAUDS[p])]


class ServoScanner:
    """Scans one port (see the module docstring). ``travel`` is servo_node's goal range, for
    the warnings; ``progress`` gets one line per pass."""

    def __init__(self, port: str, protocols: tuple[str, ...] = PROTOCOLS,
                 bauds: list[int] | None = None, ids: tuple[int, int] = DEFAULT_IDS,
                 travel: servo_modes.Travel | None = None,
                 progress: Callable[[str], None] | None = None,
                 sysfs_root: str | os.PathLike = '/sys') -> None:
        for baud in bauds or []:
            if baud not in SDK_BAUD_RATES:
                raise ValueError(f'baud {baud} is not a rate dynamixel_sdk can set '
                                 f'({", ".join(str(b) for b in SDK_BAUD_RATES)})')
        self.port_name = port
        self.protocols = tuple(p for p in PROTOCOLS if p in protocols)
        self.bauds = list(bauds) if bauds else None
        self.ids = ids
        self.travel = travel
        self.progress = progress or (lambda _line: None)
        self.sysfs_root = sysfs_root
        self._port: ScanPortHandler | None = None

    def settle_s(self) -> float:
        """How long to listen after a sweep for replies the adapter or the OS delivered late:
        twice the adapter's latency timer (FTDI, from sysfs; else the SDK's 16 ms) + 20 ms."""
        latency_ms = ftdi_latency_ms(self.port_name, self.sysfs_root)
        if latency_ms is None:
            latency_ms = port_handler.LATENCY_TIMER
        return 2e-3 * latency_ms + SETTLE_EXTRA_S

    def plan(self) -> list[tuple[int, str]]:
        return scan_plan(self.protocols, self.bauds)

    def run(self) -> ScanResult:
        start = time.monotonic()
        plan = self.plan()
        found: list[FoundServo] = []
        try:
            for n, (baud, protocol) in enumerate(plan, 1):
                self.progress(f'protocol {protocol} at {baud} bit/s, ids {self.ids[0]}-'
                              f'{min(self.ids[1], MAX_ID[protocol])} ({n}/{len(plan)}, '
                              f'{len(found)} found so far)')
                self._set_baud(baud)
                handler = PacketHandler(float(protocol))
                candidates = (self._sweep_p1(handler, baud) if protocol == '1.0'
                              else self._sweep_p2(handler, baud))
                for dxl_id in sorted(candidates):
                    servo = self._identify(handler, protocol, baud, dxl_id, candidates[dxl_id])
                    if servo is not None:
                        found.append(servo)
        except (serial.SerialException, OSError, termios.error) as exc:
            raise PortOpenError(f'{self.port_name}: port lost: {_reason(exc)}') from None
        finally:
            self._close()
        bauds = list(dict.fromkeys(b for b, _ in plan))
        return ScanResult(self.port_name, found, bauds, list(self.protocols), self.ids,
                          time.monotonic() - start)

    # -- port ----------------------------------------------------------------------------------

    def _set_baud(self, baud: int) -> None:
        if self._port is None:
            if not os.path.exists(self.port_name):
                raise PortOpenError(f'{self.port_name}: no such port (adapter unplugged?)')
            self._port = ScanPortHandler(self.port_name)
        try:
            ok = self._port.setBaudRate(baud)
        except (serial.SerialException, OSError, ValueError, termios.error) as exc:
            self._port = None
            raise PortOpenError(f'{self.port_name}: cannot open: {_reason(exc)}') from None
        if not ok:
            raise PortOpenError(f'{self.port_name}: cannot set {baud} bit/s')

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None and port.is_open:
            try:
                port.closePort()
            except Exception:  # noqa: BLE001 - the port may be gone already
                pass

    def _send(self, handler, packet: list[int]) -> None:
        result = handler.txPacket(self._port, packet)
        self._port.is_using = False
        if result != COMM_SUCCESS:
            raise DeviceError(f'{self.port_name}: cannot send a PING: '
                              f'{handler.getTxRxResult(result)}')

    def _collect(self, decoder: pk.Decoder, until: float, found: dict[int, pk.Packet],
                 wanted: int | None = None) -> None:
        """Read until ``until`` (or until ``wanted`` answered), keeping the first valid
        packet from each id."""
        while True:
            try:
                data = self._port.readPort(1024)
            except (serial.SerialException, OSError) as exc:
                raise PortOpenError(f'{self.port_name}: port lost: {_reason(exc)}') from None
            for packet in decoder.feed(bytes(data)):
                if packet.valid and packet.dxl_id < BROADCAST_ID:
                    found.setdefault(packet.dxl_id, packet)
            if (wanted is not None and wanted in found) or time.monotonic() >= until:
                return

    # -- sweeps ------------------------------------------------------------------------------

    def _ids(self, protocol: str) -> range:
        return range(self.ids[0], min(self.ids[1], MAX_ID[protocol]) + 1)

    def _sweep_p1(self, handler, baud: int) -> dict[int, pk.Packet]:
        decoder, found = pk.Decoder('1.0'), {}
        window = p1_ping_window_s(baud)
        self._port.keep_input = True
        try:
            for dxl_id in self._ids('1.0'):
                self._send(handler, _p1_ping(dxl_id))
                self._collect(decoder, time.monotonic() + window, found, wanted=dxl_id)
            self._collect(decoder, time.monotonic() + self.settle_s(), found)
        finally:
            self._port.keep_input = False
        return found

    def _sweep_p2(self, handler, baud: int) -> dict[int, pk.Packet]:
        wanted = self._ids('2.0')
        if not wanted:
            return {}                     # --ids above the P2 range (253)
        decoder, found = pk.Decoder('2.0'), {}
        packet = [0] * 10
        packet[sdk2.PKT_ID] = BROADCAST_ID
        packet[sdk2.PKT_LENGTH_L], packet[sdk2.PKT_LENGTH_H] = 3, 0
        packet[sdk2.PKT_INSTRUCTION] = INST_PING
        window = p2_broadcast_window_s(baud, wanted[-1])
        self._port.keep_input = True
        try:
            self._send(handler, packet)
            self._collect(decoder, time.monotonic() + window + self.settle_s(), found)
        finally:
            self._port.keep_input = False
        # a PING's status packet: STATUS, then error, model L, model H, firmware
        return {i: packet for i, packet in found.items()
                if i in wanted and packet.instruction == pk.STATUS and len(packet.params) >= 4}

    # -- what each servo reports ---------------------------------------------------------------

    def _confirm(self, handler, protocol: str, dxl_id: int) -> tuple[bool, int | None]:
        """PING again through the SDK with its own timeout: (answered, P2 model number)."""
        for _ in range(PING_ATTEMPTS):
            if protocol == '2.0':
                model, result, _ = handler.ping(self._port, dxl_id)
                if result == COMM_SUCCESS:
                    return True, model
            else:
                _, result, _ = handler.txRxPacket(self._port, _p1_ping(dxl_id))
                if result == COMM_SUCCESS:
                    return True, None
            self._port.is_using = False
        return False, None

    def _read(self, handler, dxl_id: int, start: int, length: int
              ) -> tuple[bytes, int] | None:
        for _ in range(PING_ATTEMPTS):
            data, result, error = handler.readTxRx(self._port, dxl_id, start, length)
            if result == COMM_SUCCESS and len(data) == length:
                return bytes(data), error
            self._port.is_using = False
        return None

    def _identify(self, handler, protocol: str, baud: int, dxl_id: int,
                  swept: pk.Packet) -> FoundServo | None:
        answered, model = self._confirm(handler, protocol, dxl_id)
        if not answered:
            return None           # a packet that decoded by chance, or a servo gone since
        servo = FoundServo(protocol, baud, dxl_id, model=model)
        if protocol == '2.0':
            servo.firmware = swept.params[3]
        else:
            head = self._read(handler, dxl_id, 0, P1_GENERIC_HEAD)
            if head is None:
                servo.warnings.append(
                    f'servo {dxl_id}: answers PING but not READ: its Status Return Level is '
                    f'0; servo_node needs {SERVO_NODE_STATUS_LEVEL} (set it in '
                    f'{servo_modes.FIX_TOOL})')
                return servo
            servo.model, servo.firmware = head[0][0] | (head[0][1] << 8), head[0][2]
        table = TABLES_BY_MODEL.get(servo.model)
        if table is None:
            servo.warnings.append(f'servo {dxl_id}: {servo.model_name} is not an MX-28: '
                                  'servo_node drives MX-28 servos only')
            return servo
        self._details(handler, servo, table)
        return servo

    def _details(self, handler, servo: FoundServo, table: ct.ControlTable) -> None:
        names = DETAIL_REGISTERS + servo_modes.SETUP_REGISTERS[table.protocol] + (
            ('hardware_error_status',) if 'hardware_error_status' in table else ())
        start, length = ct.span(table, names)
        reply = self._read(handler, servo.servo_id, start, length)
        dxl_id = servo.servo_id
        if reply is None:
            servo.warnings.append(f'servo {dxl_id}: answers PING but a READ of its control '
                                  'table failed (Status Return Level 0, or a noisy line)')
            return
        data, error = reply
        v = ct.decode_block(table, data, start, names)
        setup = servo_modes.decode_setup(table, v)
        servo.mode, servo.limits_rad = setup.mode, setup.limits_rad
        servo.torque = v['torque_enable'] == 1
        servo.position_rad = v['present_position'] * table['present_position'].unit
        servo.temperature_c = v['present_temperature'] * table['present_temperature'].unit
        servo.voltage_v = v['present_voltage'] * table['present_voltage'].unit
        servo.status_return_level = v['status_return_level']
        bits = (v['hardware_error_status'] if 'hardware_error_status' in v
                else error & sum(table.hardware_errors))
        servo.errors = table.hardware_error_words(bits)
        if not servo.usable:       # MX-28(2.0) firmware set to answer protocol 1.0
            servo.warnings.append(
                f'servo {dxl_id}: {servo.model_name} answers protocol {servo.protocol}, '
                f'but servo_node drives it on protocol {table.protocol}: set its Protocol '
                f'Type (addr {table["protocol_type"].address}) to 2 in {servo_modes.FIX_TOOL}')
        servo.warnings += servo_modes.setup_problems(dxl_id, table, setup, self.travel)
        if servo.status_return_level != SERVO_NODE_STATUS_LEVEL:
            servo.warnings.append(
                f'servo {dxl_id}: Status Return Level (addr '
                f'{table["status_return_level"].address}) is {servo.status_return_level}: '
                f'servo_node needs {SERVO_NODE_STATUS_LEVEL} (set it in '
                f'{servo_modes.FIX_TOOL})')


def _p1_ping(dxl_id: int) -> list[int]:
    packet = [0] * 6
    packet[sdk1.PKT_ID], packet[sdk1.PKT_LENGTH], packet[sdk1.PKT_INSTRUCTION] = \
        dxl_id, 2, INST_PING
    return packet


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


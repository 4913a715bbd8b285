"""Control tables of the MX-28(R): one per protocol, the only place addresses are written.

Sources: the ROBOTIS e-Manual's MX-28 and MX-28(2.0) control tables and its Protocol 1.0
and 2.0 pages, and the SDK's error-bit constants (docs/devices.md lists the pages):

* Protocol 1.0: the stock "MX-28" firmware, model number 29.
* Protocol 2.0: the "MX-28(2.0)" firmware (v39+), model number 30.

Every :class:`Register` knows its address, size, raw encoding, SI unit per count and, where
the manual gives one, its factory value and valid raw range. Names are shared by both
tables where the meaning is the same (``present_velocity`` is P1's "Present Speed",
``present_voltage`` P2's "Present Input Voltage"), so code can stay protocol-neutral.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

UNSIGNED = 'unsigned'
SIGNED = 'signed'            # two's complement over the register's size
SIGN_BIT10 = 'sign_bit10'    # P1 speed/load: bits 0-9 magnitude, bit 10 set = CW (negative)

RAD_PER_COUNT = 2.0 * math.pi / 4096.0          # 0.088 deg, 12-bit magnetic encoder
ENCODER_MAX = 4095                               # one turn: counts 0..4095
RPM = 2.0 * math.pi / 60.0                      # rad/s per rev/min
STALL_TORQUE_NM = 2.5                            # MX-28 at 12 V (e-Manual spec table)


@dataclass(frozen=True)
class Register:
    """One control-table item."""

    address: int
    size: int
    access: str = 'RW'           # 'R' or 'RW'
    encoding: str = UNSIGNED
    unit: float = 1.0            # SI value of one count (rad, rad/s, fraction, V, degC, s)
    default: int | None = None   # factory value (None: computed by the servo)
    low: int | None = None       # valid raw range (None: anything the size holds)
    high: int | None = None

    @property
    def writable(self) -> bool:
        return self.access == 'RW'

    def to_count(self, raw: int) -> int:
        """Raw unsigned register value -> signed count."""
        if self.encoding == SIGNED:
            bits = 8 * self.size
            return raw - (1 << bits) if raw & (1 << (bits - 1)) else raw
        if self.encoding == SIGN_BIT10:
            return -(raw & 0x3FF) if raw & 0x400 else raw & 0x3FF
        return raw

    def to_raw(self, count: int) -> int:
        """Signed count -> raw unsigned register value (inverse of :meth:`to_count`)."""
        if self.encoding == SIGNED:
            return count & ((1 << (8 * self.size)) - 1)
        if self.encoding == SIGN_BIT10:
            magnitude = min(abs(count), 0x3FF)
            return magnitude | 0x400 if count < 0 else magnitude
        return count

    def to_si(self, raw: int) -> float:
        return self.to_count(raw) * self.unit

    def in_range(self, raw: int) -> bool:
        count = self.to_count(raw)
        return (self.low is None or count >= self.low) and (self.high is None or count <= self.high)


@dataclass(frozen=True)
class ControlTable:
    """The registers and error meanings of one firmware."""

    protocol: str                       # '1.0' or '2.0'
    model_number: int
    memory_size: int                    # bytes of the emulated memory
    eeprom_end: int                     # addresses below are EEPROM
    registers: Mapping[str, Register]
    status_errors: Mapping[int, str]    # P1: bit mask -> meaning; P2: error number -> meaning
    hardware_errors: Mapping[int, str]  # bit mask -> meaning of the servo's hardware errors
    fault_mask: int                     # hardware bits that shut the servo down (overload...)
    state_registers: tuple[str, ...]    # what the bus reads every cycle
    goal_register: str = 'goal_position'
    indirect: tuple[tuple[int, int, int], ...] = field(default=())  # (address, data, slots)

    def __getitem__(self, name: str) -> Register:
        try:
            return self.registers[name]
        except KeyError:
            raise KeyError(f'protocol {self.protocol} control table has no register {name!r}') \
                from None

    def __contains__(self, name: str) -> bool:
        return name in self.registers

    def hardware_error_words(self, bits: int) -> list[str]:
        """Hardware error bits in words, lowest bit first."""
        words = [text for mask, text in sorted(self.hardware_errors.items()) if bits & mask]
        unknown = bits & ~sum(self.hardware_errors)
        if unknown:
            words.append(f'unknown error bits 0x{unknown:02x}')
        return words

    def status_error_words(self, error: int) -> list[str]:
        """The error byte of a status packet in words."""
        if self.protocol == '1.0':
            return [text for mask, text in sorted(self.status_errors.items()) if error & mask]
        words = []
        if error & P2_ALERT:
            words.append('alert (hardware error status set)')
        number = error & 0x7F
        if number:
            words.append(self.status_errors.get(number, f'unknown error {number}'))
        return words

    def name_at(self, address: int) -> str | None:
        for name, reg in self.registers.items():
            if reg.address == address:
                return name
        return None


# -- Protocol 1.0 -------------------------------------------------------------------------------

P1_VOLTAGE = 0x01
P1_ANGLE_LIMIT = 0x02
P1_OVERHEATING = 0x04
P1_RANGE = 0x08
P1_CHECKSUM = 0x10
P1_OVERLOAD = 0x20
P1_INSTRUCTION = 0x40

P1_STATUS_ERRORS = {
    P1_VOLTAGE: 'input voltage out of range',
    P1_ANGLE_LIMIT: 'goal outside the angle limits',
    P1_OVERHEATING: 'overheating',
    P1_RANGE: 'value out of range',
    P1_CHECKSUM: 'checksum error in the instruction',
    P1_OVERLOAD: 'overload',
    P1_INSTRUCTION: 'undefined instruction (or ACTION without REG_WRITE)',
}
# In P1 the servo's own condition bits travel in every status packet's error byte.
P1_HARDWARE_ERRORS = {b: P1_STATUS_ERRORS[b] for b in (P1_VOLTAGE, P1_OVERHEATING, P1_OVERLOAD)}

_R, _RW = 'R', 'RW'
_P1_SPEED = 0.114 * RPM
_P1 = {
    'model_number': Register(0, 2, _R, default=29),
    'firmware_version': Register(2, 1, _R, default=36),
    'id': Register(3, 1, default=1, low=0, high=253),
    'baud_rate': Register(4, 1, default=34, low=0, high=254),
    'return_delay_time': Register(5, 1, unit=2e-6, default=250, low=0, high=254),
    'cw_angle_limit': Register(6, 2, unit=RAD_PER_COUNT, default=0, low=0, high=4095),
    'ccw_angle_limit': Register(8, 2, unit=RAD_PER_COUNT, default=4095, low=0, high=4095),
    'temperature_limit': Register(11, 1, default=80, low=0, high=99),
    'min_voltage_limit': Register(12, 1, unit=0.1, default=60, low=50, high=160),
    'max_voltage_limit': Register(13, 1, unit=0.1, default=160, low=50, high=160),
    'max_torque': Register(14, 2, unit=1 / 1023, default=1023, low=0, high=1023),
    'status_return_level': Register(16, 1, default=2, low=0, high=2),
    'alarm_led': Register(17, 1, default=0x24, low=0, high=0x7F),
    'shutdown': Register(18, 1, default=0x24, low=0, high=0x7F),
    'multi_turn_offset': Register(20, 2, _RW, SIGNED, default=0, low=-24576, high=24576),
    'resolution_divider': Register(22, 1, default=1, low=1, high=4),
    'torque_enable': Register(24, 1, default=0, low=0, high=1),
    'led': Register(25, 1, default=0, low=0, high=1),
    'd_gain': Register(26, 1, default=0),
    'i_gain': Register(27, 1, default=0),
    'p_gain': Register(28, 1, default=32),
    'goal_position': Register(30, 2, unit=RAD_PER_COUNT, low=0, high=4095),
    'moving_speed': Register(32, 2, unit=_P1_SPEED, default=0, low=0, high=2047),
    'torque_limit': Register(34, 2, unit=1 / 1023, default=1023, low=0, high=1023),
    'present_position': Register(36, 2, _R, unit=RAD_PER_COUNT),
    'present_velocity': Register(38, 2, _R, SIGN_BIT10, unit=_P1_SPEED),
    'present_load': Register(40, 2, _R, SIGN_BIT10, unit=0.001),
    'present_voltage': Register(42, 1, _R, unit=0.1),
    'present_temperature': Register(43, 1, _R, unit=1.0),
    'registered': Register(44, 1, _R, default=0),
    'moving': Register(46, 1, _R, default=0),
    'lock': Register(47, 1, default=0, low=0, high=1),
    'punch': Register(48, 2, default=0, low=0, high=1023),
    'realtime_tick': Register(50, 2, _R, unit=0.001),
    'goal_acceleration': Register(73, 1, default=0, low=0, high=254),
}

PROTOCOL1 = ControlTable(
    protocol='1.0', model_number=29, memory_size=74, eeprom_end=24, registers=_P1,
    status_errors=P1_STATUS_ERRORS, hardware_errors=P1_HARDWARE_ERRORS,
    fault_mask=P1_OVERHEATING | P1_OVERLOAD,
    # one contiguous block, torque_enable(24) .. moving(46): 23 bytes per servo
    state_registers=('torque_enable', 'goal_position', 'torque_limit', 'present_position',
                     'present_velocity', 'present_load', 'present_voltage',
                     'present_temperature', 'moving'),
)

# -- Protocol 2.0 -------------------------------------------------------------------------------

P2_ALERT = 0x80
P2_RESULT_FAIL, P2_INSTRUCTION, P2_CRC, P2_DATA_RANGE, P2_DATA_LENGTH, P2_DATA_LIMIT, \
    P2_ACCESS = range(1, 8)
P2_STATUS_ERRORS = {
    P2_RESULT_FAIL: 'result fail (instruction could not be processed)',
    P2_INSTRUCTION: 'undefined instruction (or ACTION without REG_WRITE)',
    P2_CRC: 'CRC error in the instruction',
    P2_DATA_RANGE: 'data out of range',
    P2_DATA_LENGTH: 'data length does not fit the item',
    P2_DATA_LIMIT: 'data beyond the limit',
    P2_ACCESS: 'access error (read-only item, or EEPROM written with torque on)',
}

P2_HW_VOLTAGE = 0x01
P2_HW_OVERHEATING = 0x04
P2_HW_ENCODER = 0x08
P2_HW_SHOCK = 0x10
P2_HW_OVERLOAD = 0x20
P2_HARDWARE_ERRORS = {
    P2_HW_VOLTAGE: 'input voltage out of range',
    P2_HW_OVERHEATING: 'overheating',
    P2_HW_ENCODER: 'motor encoder error',
    P2_HW_SHOCK: 'electrical shock (motor circuit)',
    P2_HW_OVERLOAD: 'overload',
}

_P2_SPEED = 0.229 * RPM
_P2 = {
    'model_number': Register(0, 2, _R, default=30),
    'model_information': Register(2, 4, _R, default=0),
    'firmware_version': Register(6, 1, _R, default=41),
    'id': Register(7, 1, default=1, low=0, high=252),
    'baud_rate': Register(8, 1, default=1, low=0, high=7),
    'return_delay_time': Register(9, 1, unit=2e-6, default=250, low=0, high=254),
    'drive_mode': Register(10, 1, default=0, low=0, high=5),
    'operating_mode': Register(11, 1, default=3, low=0, high=16),
    'secondary_id': Register(12, 1, default=255, low=0, high=255),
    'protocol_type': Register(13, 1, default=2, low=1, high=2),
    'homing_offset': Register(20, 4, _RW, SIGNED, unit=RAD_PER_COUNT, default=0,
                              low=-1044479, high=1044479),
    'moving_threshold': Register(24, 4, unit=_P2_SPEED, default=10, low=0, high=1023),
    'temperature_limit': Register(31, 1, default=80, low=0, high=100),
    'max_voltage_limit': Register(32, 2, unit=0.1, default=160, low=95, high=160),
    'min_voltage_limit': Register(34, 2, unit=0.1, default=95, low=95, high=160),
    'pwm_limit': Register(36, 2, default=885, low=0, high=885),
    'acceleration_limit': Register(40, 4, default=32767, low=0, high=32767),
    'velocity_limit': Register(44, 4, unit=_P2_SPEED, default=380, low=0, high=1023),
    'max_position_limit': Register(48, 4, unit=RAD_PER_COUNT, default=4095, low=0, high=4095),
    'min_position_limit': Register(52, 4, unit=RAD_PER_COUNT, default=0, low=0, high=4095),
    'shutdown': Register(63, 1, default=0x34, low=0, high=0x3D),
    'torque_enable': Register(64, 1, default=0, low=0, high=1),
    'led': Register(65, 1, default=0, low=0, high=1),
    'status_return_level': Register(68, 1, default=2, low=0, high=2),
    'registered_instruction': Register(69, 1, _R, default=0),
    'hardware_error_status': Register(70, 1, _R, default=0),
    'velocity_i_gain': Register(76, 2, default=1920, low=0, high=16383),
    'velocity_p_gain': Register(78, 2, default=100, low=0, high=16383),
    'position_d_gain': Register(80, 2, default=0, low=0, high=16383),
    'position_i_gain': Register(82, 2, default=0, low=0, high=16383),
    'position_p_gain': Register(84, 2, default=850, low=0, high=16383),
    'feedforward_2nd_gain': Register(88, 2, default=0, low=0, high=16383),
    'feedforward_1st_gain': Register(90, 2, default=0, low=0, high=16383),
    # 1..127 arm it (20 ms each), 0 disarms and clears; the servo sets -1 when it fired
    'bus_watchdog': Register(98, 1, _RW, SIGNED, unit=0.02, default=0, low=0, high=127),
    'goal_pwm': Register(100, 2, _RW, SIGNED, default=0, low=-885, high=885),
    'goal_velocity': Register(104, 4, _RW, SIGNED, unit=_P2_SPEED, default=0,
                              low=-1023, high=1023),
    'profile_acceleration': Register(108, 4, default=0, low=0, high=32767),
    'profile_velocity': Register(112, 4, unit=_P2_SPEED, default=0, low=0, high=32767),
    'goal_position': Register(116, 4, _RW, SIGNED, unit=RAD_PER_COUNT,
                              low=-1048575, high=1048575),
    'realtime_tick': Register(120, 2, _R, unit=0.001),
    'moving': Register(122, 1, _R, default=0),
    'moving_status': Register(123, 1, _R, default=0),
    'present_pwm': Register(124, 2, _R, SIGNED),
    'present_load': Register(126, 2, _R, SIGNED, unit=0.001),
    'present_velocity': Register(128, 4, _R, SIGNED, unit=_P2_SPEED),
    'present_position': Register(132, 4, _R, SIGNED, unit=RAD_PER_COUNT),
    'velocity_trajectory': Register(136, 4, _R, SIGNED, unit=_P2_SPEED),
    'position_trajectory': Register(140, 4, _R, SIGNED, unit=RAD_PER_COUNT),
    'present_voltage': Register(144, 2, _R, unit=0.1),
    'present_temperature': Register(146, 1, _R, unit=1.0),
}

# Indirect addressing: (first address slot, first data slot, count); slot n of a range maps
# data byte (data + n) to the byte whose address is stored at (address + 2n).
_P2_INDIRECT = ((168, 224, 28), (578, 634, 28))
for _addr, _data, _count in _P2_INDIRECT:
    _first = 1 if _addr == 168 else 29
    for _n in range(_count):
        _P2[f'indirect_address_{_first + _n}'] = Register(_addr + 2 * _n, 2, default=_data + _n,
                                                         low=64, high=661)
        _P2[f'indirect_data_{_first + _n}'] = Register(_data + _n, 1)

PROTOCOL2 = ControlTable(
    protocol='2.0', model_number=30, memory_size=662, eeprom_end=64, registers=_P2,
    status_errors=P2_STATUS_ERRORS, hardware_errors=P2_HARDWARE_ERRORS,
    fault_mask=P2_HW_OVERHEATING | P2_HW_OVERLOAD | P2_HW_SHOCK | P2_HW_ENCODER,
    # read through indirect data 1..16 so one 16-byte sync read carries all of it
    state_registers=('torque_enable', 'hardware_error_status', 'moving', 'present_load',
                     'present_velocity', 'present_position', 'present_voltage',
                     'present_temperature'),
    indirect=_P2_INDIRECT,
)

# P2 Operating Mode register values (MX-28(2.0) has 1, 3, 4 and 16; 0 and 5 are MX-64/106)
P2_OPERATING_MODES = {0: 'current', 1: 'velocity', 3: 'position', 4: 'extended_position',
                      5: 'current_based_position', 16: 'pwm'}

TABLES = {'1.0': PROTOCOL1, '2.0': PROTOCOL2}


def table_for(protocol: str | float) -> ControlTable:
    """The control table of ``protocol`` (1.0 or 2.0, as a number or a string)."""
    try:
        return TABLES[f'{float(protocol):.1f}']
    except (KeyError, ValueError):
        raise ValueError(f'unknown Dynamixel protocol {protocol!r} (use 1.0 or 2.0)') from None


def indirect_layout(table: ControlTable) -> list[tuple[str, int, int]]:
    """P2: (register, first indirect slot number, size) of the state registers, packed."""
    layout, slot = [], 1
    for name in table.state_registers:
        layout.append((name, slot, table[name].size))
        slot += table[name].size
    return layout


def state_block(table: ControlTable) -> tuple[int, int]:
    """(start address, length) of the block the bus reads every cycle.

    P1: the contiguous span of the state registers. P2: indirect data 1..N (see
    :func:`indirect_layout`).
    """
    if table.protocol == '2.0':
        layout = indirect_layout(table)
        length = sum(size for _, _, size in layout)
        return table['indirect_data_1'].address, length
    return span(table, table.state_registers)


def span(table: ControlTable, names: tuple[str, ...] | list[str]) -> tuple[int, int]:
    """(start address, length) of the shortest block that holds every register in ``names``."""
    regs = [table[name] for name in names]
    start = min(r.address for r in regs)
    return start, max(r.address + r.size for r in regs) - start


def decode_block(table: ControlTable, data: bytes, start: int,
                 names: tuple[str, ...] | list[str] | None = None) -> dict[str, int]:
    """Signed counts of the registers (all, or ``names``) that lie wholly in ``data``, a
    block read from address ``start``."""
    out = {}
    for name, reg in table.registers.items():
        if names is not None and name not in names:
            continue
        offset = reg.address - start
        if offset >= 0 and offset + reg.size <= len(data):
            out[name] = reg.to_count(int.from_bytes(data[offset:offset + reg.size], 'little'))
    return out


# The Baud Rate register: P1 values 0..249 give 2 Mbit/s / (value + 1) (34 -> 57 142, the
# "57600"), plus three fixed high rates; P2 values index a list.
P1_BAUD_CLOCK = 2_000_000
P1_HIGH_BAUDS = {250: 2_250_000, 251: 2_500_000, 252: 3_000_000}
P2_BAUDS = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
            6: 4_000_000, 7: 4_500_000}
BAUD_TOLERANCE = 0.03       # a UART still reads bytes sent this far off its rate


def baud_of(table: ControlTable, value: int) -> float | None:
    """The bit rate a Baud Rate register ``value`` sets (None: not a valid value)."""
    if table.protocol == '2.0':
        return float(P2_BAUDS[value]) if value in P2_BAUDS else None
    if value in P1_HIGH_BAUDS:
        return float(P1_HIGH_BAUDS[value])
    return P1_BAUD_CLOCK / (value + 1) if 0 <= value < min(P1_HIGH_BAUDS) else None


def baud_value(table: ControlTable, baud: float) -> int | None:
    """The Baud Rate register value for ``baud`` (within :data:`BAUD_TOLERANCE`), or None."""
    values = P2_BAUDS if table.protocol == '2.0' else range(max(P1_HIGH_BAUDS) + 1)
    best = min(values, key=lambda v: abs((baud_of(table, v) or 0.0) - baud))
    rate = baud_of(table, best)
    return best if rate and abs(rate - baud) <= BAUD_TOLERANCE * baud else None

"""Operating mode and angle limits of an MX-28: do goal positions act, over servo_node's travel?

servo_node moves a servo by writing goal positions within one turn (encoder counts 0..4095).
The servo obeys them only in one mode per firmware, and only inside its own limits:

* Protocol 1.0 (MX-28 firmware) has no mode register: the CW/CCW Angle Limits decide.
  0/0 is wheel mode (goal positions do nothing; the servo turns at its Moving Speed),
  4095/4095 multi-turn mode, anything else joint mode, which refuses goals outside CW..CCW.
* Protocol 2.0 (MX-28(2.0) firmware) has the Operating Mode register: 3 is position
  control, which refuses goals outside Min..Max Position Limit; 1 velocity and 16 PWM
  ignore goal positions.

Multi-turn (P1 4095/4095) and extended position (P2 mode 4) are refused too: there the
position counts turns and the servo's limits do not apply, so a goal servo_node computes
within one turn could wind the spool through several turns.

:func:`setup_problems` turns what a servo reports into one sentence per problem, naming the
register, its address and value and the fix. Nothing here writes to a servo: the registers
are EEPROM, and changing them is the user's decision (Dynamixel Wizard).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.interfaces import DeviceError

P2_OPERATING_MODES = ct.P2_OPERATING_MODES
P1_WHEEL, P1_MULTI_TURN = (0, 0), (ct.ENCODER_MAX, ct.ENCODER_MAX)
POSITION_MODES = frozenset({'joint', 'position'})       # goal positions act, within one turn
GOALS_IGNORED = frozenset({'wheel', 'velocity', 'pwm', 'current'})   # the goal does nothing
SETUP_REGISTERS = {'1.0': ('cw_angle_limit', 'ccw_angle_limit'),
                   '2.0': ('operating_mode', 'max_position_limit', 'min_position_limit')}
_LIMIT_REGISTERS = {'1.0': ('cw_angle_limit', 'ccw_angle_limit', 'CW/CCW Angle Limit'),
                    '2.0': ('min_position_limit', 'max_position_limit',
                            'Min/Max Position Limit')}
_MODE_WORDS = {'wheel': 'wheel mode, where goal positions do nothing (the servo turns at '
                        'its Moving Speed)',
               'multi_turn': 'multi-turn mode, where the position counts turns and the angle '
                             'limits do not apply',
               'velocity': 'velocity mode, where goal positions do nothing',
               'pwm': 'PWM mode, where goal positions do nothing',
               'current': 'current mode, where goal positions do nothing',
               'extended_position': 'extended position (multi-turn) mode, where the position '
                                    'counts turns and the position limits do not apply',
               'current_based_position': 'current-based position mode, which the MX-28 does '
                                         'not have'}
FIX_TOOL = 'Dynamixel Wizard'


class ServoModeError(DeviceError):
    """A servo is in a mode (or has limits) in which servo_node's goals would not act."""


@dataclass(frozen=True)
class ServoSetup:
    """What decides whether goal positions act: the mode and the limits [encoder counts]."""

    protocol: str                   # '1.0' or '2.0'
    mode: str                       # joint, wheel, multi_turn | position, velocity, pwm, ...
    limits: tuple[int, int]         # P1 (CW, CCW) Angle Limit; P2 (Min, Max) Position Limit
    operating_mode: int | None = None   # P2's register value; None on P1

    @property
    def positions_act(self) -> bool:
        """Goal positions move the servo (within its limits)."""
        return self.mode in POSITION_MODES

    @property
    def limits_rad(self) -> tuple[float, float]:
        """The limits as raw shaft angles (count x 2 pi/4096, the frame of zero_offsets_rad)."""
        return self.limits[0] * ct.RAD_PER_COUNT, self.limits[1] * ct.RAD_PER_COUNT


@dataclass(frozen=True)
class Travel:
    """servo_node's goal range for one servo: [min_rad, max_rad] from its zero and sign."""

    min_rad: float
    max_rad: float
    zero_rad: float = math.pi
    direction: int = 1

    def counts(self) -> tuple[int, int]:
        """The encoder counts the ends of the travel map to (as the bus converts goals)."""
        ends = [round((self.direction * r + self.zero_rad) / ct.RAD_PER_COUNT)
                for r in (self.min_rad, self.max_rad)]
        return min(ends), max(ends)


def decode_setup(table: ct.ControlTable, values: Mapping[str, int]) -> ServoSetup:
    """The mode and limits from the registers of :data:`SETUP_REGISTERS` (signed counts)."""
    if table.protocol == '1.0':
        limits = (values['cw_angle_limit'], values['ccw_angle_limit'])
        mode = ('wheel' if limits == P1_WHEEL else
                'multi_turn' if limits == P1_MULTI_TURN else 'joint')
        return ServoSetup('1.0', mode, limits)
    raw = values['operating_mode']
    return ServoSetup('2.0', P2_OPERATING_MODES.get(raw, 'unknown'),
                      (values['min_position_limit'], values['max_position_limit']), raw)


def mode_registers(table: ct.ControlTable, mode: str) -> dict[str, int]:
    """Register values that put a servo in ``mode`` (for the emulator and tests)."""
    if table.protocol == '1.0':
        limits = {'wheel': P1_WHEEL, 'multi_turn': P1_MULTI_TURN,
                  'joint': (0, ct.ENCODER_MAX)}.get(mode)
        if limits is None:
            raise ValueError(f'protocol 1.0 modes are joint, wheel, multi_turn; not {mode!r}')
        return {'cw_angle_limit': limits[0], 'ccw_angle_limit': limits[1]}
    for value, name in P2_OPERATING_MODES.items():
        if name == mode:
            return {'operating_mode': value}
    raise ValueError(f'protocol 2.0 modes are {", ".join(P2_OPERATING_MODES.values())}; '
                     f'not {mode!r}')


def _mode_register(table: ct.ControlTable, setup: ServoSetup) -> str:
    if table.protocol == '1.0':
        low, high, label = _LIMIT_REGISTERS['1.0']
        return (f'{label} (addr {table[low].address}/{table[high].address}) are '
                f'{setup.limits[0]}/{setup.limits[1]}')
    return f'Operating Mode (addr {table["operating_mode"].address}) is {setup.operating_mode}'


def _mode_fix(table: ct.ControlTable) -> str:
    if table.protocol == '1.0':
        return f'set them to 0/{ct.ENCODER_MAX} (joint mode) in {FIX_TOOL}'
    return f'set it to 3 (position control) in {FIX_TOOL}'


def setup_problems(servo_id: int, table: ct.ControlTable, setup: ServoSetup,
                   travel: Travel | None = None) -> list[str]:
    """Why servo_node must not drive this servo, one sentence each (empty: it may).

    ``travel`` (servo_node's goal range for this servo) adds the check that the servo's own
    limits let it reach every goal in it; without it only the mode is checked.
    """
    if not setup.positions_act:
        words = _MODE_WORDS.get(setup.mode, 'not a mode servo_node can drive')
        return [f'servo {servo_id}: {_mode_register(table, setup)} = {words}: '
                f'{_mode_fix(table)}']
    if travel is None:
        return []
    lo, hi = travel.counts()
    span = (f"servo_node's travel {travel.min_rad:g}..{travel.max_rad:g} rad (counts "
            f'{lo}..{hi} from zero_offsets_rad {travel.zero_rad:.4f}, direction '
            f'{travel.direction:+d})')
    if lo < 0 or hi > ct.ENCODER_MAX:
        return [f'servo {servo_id}: {span} leaves one turn (counts 0..{ct.ENCODER_MAX}), '
                'where the position reading wraps: fix zero_offsets_rad or the travel']
    low_reg, high_reg, label = _LIMIT_REGISTERS[table.protocol]
    low, high = setup.limits
    if low <= lo and hi <= high:
        return []
    return [f'servo {servo_id}: {label} (addr {table[low_reg].address}/'
            f'{table[high_reg].address}) are {low}/{high}, narrower than {span}, so the servo '
            f'would refuse part of it: set them to 0/{ct.ENCODER_MAX} in {FIX_TOOL} (at most '
            f'{lo} and at least {hi}), or narrow position_min_rad/position_max_rad']

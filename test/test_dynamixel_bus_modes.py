"""DynamixelBus refuses servos in which goal positions would not act (against the emulator).

Each refusal happens at open (so at start and on every reconnect), says what to change in
one line, switches a refused servo's torque off and writes nothing else to it.
"""

from __future__ import annotations

import math

import pytest
from servo_testing import patient_sdk  # noqa: F401 - autouse fixture

from scan_ros.hardware.dynamixel.bus import DynamixelBus
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.dynamixel.servo_modes import ServoModeError
from scan_ros.hardware.interfaces import CommunicationError

TRAVEL = (-0.5, 1.5)
FACTORY_RETURN_DELAY = 250       # the emulator's servos keep the factory value: the bus
#                                  would write 0 (return_delay_s) to a servo it accepts


def make(emu: DynamixelEmulator, travel=TRAVEL, **kwargs) -> DynamixelBus:
    kwargs.setdefault('protocol', float(emu.protocol))
    return DynamixelBus(DynamixelConfig(port=emu.path, **kwargs), travel_rad=travel)


def opened(bus: DynamixelBus, attempts: int = 3) -> None:
    """bus.open(), again after a transaction lost to a stalled emulator thread (a loaded
    machine), as servo_node's reconnect would; a refusal is raised at once."""
    for attempt in range(attempts):
        try:
            bus.open()
            return
        except CommunicationError:
            if attempt == attempts - 1:
                raise


def refused(emu: DynamixelEmulator, **kwargs) -> str:
    bus = make(emu, **kwargs)
    with pytest.raises(ServoModeError) as exc:
        opened(bus)
    assert not bus.is_open
    text = str(exc.value)
    assert '\n' not in text and text.startswith(f'{emu.path}: ') and \
        text.endswith('torque stays off')
    return text


CASES = [
    ('1.0', {'cw_angle_limit': 0, 'ccw_angle_limit': 0},
     'servo 2: CW/CCW Angle Limit (addr 6/8) are 0/0 = wheel mode', 'set them to 0/4095'),
    ('1.0', {'cw_angle_limit': 4095, 'ccw_angle_limit': 4095},
     'servo 2: CW/CCW Angle Limit (addr 6/8) are 4095/4095 = multi-turn mode',
     'set them to 0/4095'),
    ('1.0', {'cw_angle_limit': 2000, 'ccw_angle_limit': 4095},
     'servo 2: CW/CCW Angle Limit (addr 6/8) are 2000/4095, narrower than', 'at most 1722'),
    ('2.0', {'operating_mode': 1},
     'servo 2: Operating Mode (addr 11) is 1 = velocity mode', 'set it to 3 (position'),
    ('2.0', {'operating_mode': 16}, 'servo 2: Operating Mode (addr 11) is 16 = PWM mode',
     'set it to 3 (position'),
    ('2.0', {'operating_mode': 4},
     'servo 2: Operating Mode (addr 11) is 4 = extended position', 'set it to 3 (position'),
    ('2.0', {'max_position_limit': 3000},
     'servo 2: Min/Max Position Limit (addr 52/48) are 0/3000, narrower than',
     'at least 3026'),
]


@pytest.mark.parametrize('protocol,registers,says,fix', CASES,
                         ids=[f'{c[0]}-{c[2].split("= ")[-1][:20]}' for c in CASES])
def test_refused_at_open_with_the_register_and_the_fix_and_nothing_written(
        protocol, registers, says, fix):
    with DynamixelEmulator(protocol, (1, 2)) as emu:
        for name, value in registers.items():
            emu.write(2, name, value)
        text = refused(emu, return_delay_s=0.0)
        assert says in text and fix in text and 'Dynamixel Wizard' in text
        assert 'servo 1' not in text                       # servo 1 is fine
        assert emu.counters['write_instructions'] == 0     # not even to the good servo
        for servo in (1, 2):
            assert emu.read(servo, 'return_delay_time') == FACTORY_RETURN_DELAY
            assert emu.read(servo, 'torque_enable') == 0
        for name, value in registers.items():
            assert emu.read(2, name) == value


def test_every_refused_servo_is_named_in_the_one_line():
    with DynamixelEmulator('1.0', (1, 2)) as emu:
        emu.set_mode(1, 'wheel')
        emu.set_mode(2, 'multi_turn')
        text = refused(emu)
        assert 'servo 1: CW/CCW Angle Limit (addr 6/8) are 0/0' in text
        assert 'servo 2: CW/CCW Angle Limit (addr 6/8) are 4095/4095' in text


@pytest.mark.parametrize('protocol,mode', [('1.0', 'wheel'), ('2.0', 'velocity')])
def test_a_refused_servo_with_torque_on_is_switched_off_and_only_that_is_written(protocol,
                                                                               mode):
    with DynamixelEmulator(protocol, (1, 2)) as emu:
        emu.set_mode(2, mode)
        emu.write(2, 'torque_enable', 1)         # e.g. left on by Dynamixel Wizard
        refused(emu)
        assert emu.read(2, 'torque_enable') == 0
        assert emu.counters['write_instructions'] == 1
        assert emu.read(2, 'return_delay_time') == FACTORY_RETURN_DELAY


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_refused_again_on_reconnect(protocol):
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        bus = make(emu)
        opened(bus)                                  # factory joint/position mode: fine
        assert bus.setups[1].mode in ('joint', 'position')
        bus.close()
        emu.set_mode(1, 'wheel' if protocol == '1.0' else 'pwm')
        refused(emu)
        emu.set_mode(1, 'joint' if protocol == '1.0' else 'position')
        opened(bus)                                  # fixed in Wizard: accepted again
        bus.close()


def test_the_travel_is_read_at_every_open():
    with DynamixelEmulator('2.0', (1, 2), return_delay_s=0.0) as emu:
        emu.write(1, 'max_position_limit', 3100)     # covers 1.5 rad (3026), not 1.6 (3091+)
        travel = [-0.5, 1.5]
        bus = make(emu, travel=lambda: tuple(travel))
        opened(bus)
        bus.close()
        travel[1] = 2.0
        with pytest.raises(ServoModeError, match='are 0/3100, narrower than servo_node'):
            opened(bus)


def test_without_a_travel_only_modes_are_refused():
    with DynamixelEmulator('1.0', (1, 2), return_delay_s=0.0) as emu:
        emu.write(1, 'cw_angle_limit', 2000)
        bus = make(emu, travel=None)
        opened(bus)
        bus.close()
        emu.set_mode(2, 'wheel')
        with pytest.raises(ServoModeError, match='servo 2: CW/CCW'):
            opened(bus)


def test_zero_offsets_and_directions_decide_which_counts_the_travel_needs():
    # limits 500..2400 hold the travel -0.5..1.5 rad only when it runs downwards from 2048
    with DynamixelEmulator('1.0', (1, 2), return_delay_s=0.0) as emu:
        for servo in (1, 2):
            emu.write(servo, 'cw_angle_limit', 500)
            emu.write(servo, 'ccw_angle_limit', 2400)
        text = refused(emu, directions=[-1, 1], zero_offsets_rad=[math.pi, math.pi])
        assert 'servo 1' not in text and 'servo 2: CW/CCW Angle Limit (addr 6/8) are ' \
            '500/2400' in text


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_a_servo_at_another_baud_rate_does_not_answer(protocol):
    with DynamixelEmulator(protocol, (1, 2), baud_rate=57600, return_delay_s=0.0) as emu:
        bus = make(emu, baud_rate=1000000)
        with pytest.raises(CommunicationError, match='does not answer at 1000000 bit/s'):
            bus.open()
        bus = make(emu, baud_rate=57600)
        opened(bus)
        assert set(bus.read_states()) == {1, 2}
        bus.close()

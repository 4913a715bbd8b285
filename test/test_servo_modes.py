"""The mode-and-limits rule (servo_modes): which MX-28 setups servo_node refuses, and why."""

from __future__ import annotations

import math

import pytest

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import servo_modes as sm

P1, P2 = ct.PROTOCOL1, ct.PROTOCOL2
TRAVEL = sm.Travel(-0.5, 1.5)               # servo_node's defaults, zero at pi, direction +1


def p1(cw: int, ccw: int) -> sm.ServoSetup:
    return sm.decode_setup(P1, {'cw_angle_limit': cw, 'ccw_angle_limit': ccw})


def p2(mode: int, low: int = 0, high: int = ct.ENCODER_MAX) -> sm.ServoSetup:
    return sm.decode_setup(P2, {'operating_mode': mode, 'min_position_limit': low,
                                'max_position_limit': high})


@pytest.mark.parametrize('cw,ccw,mode', [(0, 4095, 'joint'), (0, 0, 'wheel'),
                                         (4095, 4095, 'multi_turn'), (1000, 3000, 'joint'),
                                         (0, 1, 'joint')])
def test_p1_mode_comes_from_the_angle_limits(cw, ccw, mode):
    setup = p1(cw, ccw)
    assert (setup.mode, setup.limits, setup.operating_mode) == (mode, (cw, ccw), None)
    assert setup.positions_act == (mode == 'joint')


@pytest.mark.parametrize('value,mode', [(1, 'velocity'), (3, 'position'),
                                        (4, 'extended_position'), (16, 'pwm'), (0, 'current'),
                                        (7, 'unknown')])
def test_p2_mode_comes_from_the_operating_mode_register(value, mode):
    setup = p2(value)
    assert (setup.mode, setup.operating_mode) == (mode, value)
    assert setup.positions_act == (mode == 'position')


def test_wheel_mode_is_refused_naming_the_registers_and_the_fix():
    [line] = sm.setup_problems(2, P1, p1(0, 0), TRAVEL)
    assert line.startswith('servo 2: CW/CCW Angle Limit (addr 6/8) are 0/0 = wheel mode')
    assert 'goal positions do nothing' in line
    assert line.endswith('set them to 0/4095 (joint mode) in Dynamixel Wizard')


def test_multi_turn_is_refused_because_the_position_counts_turns():
    [line] = sm.setup_problems(1, P1, p1(4095, 4095))
    assert 'are 4095/4095 = multi-turn mode' in line and 'counts turns' in line
    assert 'set them to 0/4095' in line


@pytest.mark.parametrize('value,words', [(1, 'velocity mode'), (16, 'PWM mode'),
                                         (4, 'extended position (multi-turn) mode'),
                                         (0, 'current mode')])
def test_p2_modes_other_than_position_are_refused(value, words):
    [line] = sm.setup_problems(3, P2, p2(value), TRAVEL)
    assert line.startswith(f'servo 3: Operating Mode (addr 11) is {value} = {words}')
    assert line.endswith('set it to 3 (position control) in Dynamixel Wizard')


def test_limits_that_cover_the_travel_are_accepted():
    assert sm.setup_problems(1, P1, p1(0, 4095), TRAVEL) == []
    assert sm.setup_problems(1, P2, p2(3), TRAVEL) == []
    lo, hi = TRAVEL.counts()
    assert sm.setup_problems(1, P1, p1(lo, hi), TRAVEL) == []      # exactly the travel
    assert sm.setup_problems(1, P2, p2(3, lo, hi), TRAVEL) == []


@pytest.mark.parametrize('table,make,label', [
    (P1, lambda lo, hi: p1(lo, hi), 'CW/CCW Angle Limit (addr 6/8)'),
    (P2, lambda lo, hi: p2(3, lo, hi), 'Min/Max Position Limit (addr 52/48)')])
def test_limits_narrower_than_the_travel_are_refused_at_either_end(table, make, label):
    lo, hi = TRAVEL.counts()
    for limits in [(lo + 1, hi), (lo, hi - 1), (2048, 2100)]:
        [line] = sm.setup_problems(2, table, make(*limits), TRAVEL)
        assert line.startswith(f'servo 2: {label} are {limits[0]}/{limits[1]}, narrower than '
                               "servo_node's travel -0.5..1.5 rad")
        assert f'(counts {lo}..{hi}' in line
        assert f'at most {lo} and at least {hi}' in line and 'Dynamixel Wizard' in line


def test_without_a_travel_only_the_mode_is_checked():
    assert sm.setup_problems(1, P1, p1(2000, 2100)) == []
    assert sm.setup_problems(1, P1, p1(0, 0)) != []


def test_travel_counts_follow_the_zero_offset_and_the_direction():
    unit = ct.RAD_PER_COUNT
    assert TRAVEL.counts() == (round(math.pi / unit - 0.5 / unit),
                               round(math.pi / unit + 1.5 / unit))
    reverse = sm.Travel(-0.5, 1.5, zero_rad=math.pi, direction=-1)
    assert reverse.counts() == (round((math.pi - 1.5) / unit), round((math.pi + 0.5) / unit))
    # a travel the limits cover one way round can be refused the other way round
    lo, hi = TRAVEL.counts()
    assert sm.setup_problems(1, P1, p1(lo, hi), reverse) != []


def test_a_travel_that_leaves_one_turn_is_refused_whatever_the_limits():
    travel = sm.Travel(-0.5, 1.5, zero_rad=0.2)           # -0.5 rad is below count 0
    [line] = sm.setup_problems(1, P1, p1(0, 4095), travel)
    assert 'leaves one turn (counts 0..4095)' in line and 'zero_offsets_rad' in line


@pytest.mark.parametrize('table,mode', [(P1, m) for m in ('joint', 'wheel', 'multi_turn')]
                         + [(P2, m) for m in ct.P2_OPERATING_MODES.values()])
def test_mode_registers_round_trip(table, mode):
    values = {'cw_angle_limit': 0, 'ccw_angle_limit': 4095, 'operating_mode': 3,
              'min_position_limit': 0, 'max_position_limit': 4095}
    values.update(sm.mode_registers(table, mode))
    assert sm.decode_setup(table, values).mode == mode


def test_unknown_mode_names_are_rejected():
    with pytest.raises(ValueError, match='protocol 1.0 modes'):
        sm.mode_registers(P1, 'velocity')
    with pytest.raises(ValueError, match='protocol 2.0 modes'):
        sm.mode_registers(P2, 'wheel')


def test_the_registers_read_for_the_check_form_one_short_block():
    assert ct.span(P1, sm.SETUP_REGISTERS['1.0']) == (6, 4)
    assert ct.span(P2, sm.SETUP_REGISTERS['2.0']) == (11, 45)
    data = bytes([0, 0, 0xFF, 0x0F])                        # CW 0, CCW 4095
    assert ct.decode_block(P1, data, 6) == {'cw_angle_limit': 0, 'ccw_angle_limit': 4095}


@pytest.mark.parametrize('table,value,baud', [(P1, 1, 1e6), (P1, 34, 2e6 / 35),
                                              (P1, 207, 2e6 / 208), (P1, 250, 2.25e6),
                                              (P1, 252, 3e6), (P2, 1, 57600), (P2, 7, 4.5e6)])
def test_baud_register_values(table, value, baud):
    assert ct.baud_of(table, value) == pytest.approx(baud)
    assert ct.baud_value(table, round(baud)) == value


def test_baud_rates_the_register_cannot_express():
    assert ct.baud_value(P2, 19200) is None and ct.baud_value(P1, 4000000) is None
    assert ct.baud_value(P1, 57600) == 34          # 57 142 is within a UART's tolerance
    assert ct.baud_of(P1, 253) is None and ct.baud_of(P2, 8) is None

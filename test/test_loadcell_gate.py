"""The two rules that decide which parsed frames become readings (loadcell/gate.py)."""

from __future__ import annotations

import math

import pytest

from scan_ros.hardware.loadcell.emulator import encode_ascii_line, encode_xk3190_eq
from scan_ros.hardware.loadcell.gate import (
    JumpCheck,
    ReadingGate,
    TemplateLock,
    WireClock,
    frame_force,
)
from scan_ros.hardware.loadcell.parsers import AsciiLineParser, Frame, make_parser

KG = 9.80665


def shapes(parser, data: bytes) -> list[str]:
    return [e.shape for e in parser.feed(data) if isinstance(e, Frame)]


# ---- frame shapes -------------------------------------------------------------------------

def test_shape_ignores_digits_sign_and_padding_but_not_layout():
    p = AsciiLineParser()
    same = shapes(p, b'ST,GS,+  5.120kg\r\nUS,NT,- 15.125kg\r\nST,GS,+123.456kg\r\n')
    assert len(set(same)) == 1 and same[0] == 'AA,AA,s999.999kg'
    different = shapes(p, b'ST,GS,+  5.12kg\r\n'      # two decimals
                          b'ST,GS,+  5.120\r\n'       # no unit
                          b'ST,GS,   5.120kg\r\n'     # a blank where the sign goes
                          b'ST,GS,+ 5.120kg\r\n'      # a digit lost
                          b'ST,GS,+  5.1  kg\r\n')    # cut short and padded
    assert len(set(different + same[:1])) == 6


def test_equals_shape_keeps_the_point_and_the_sign_position():
    p = make_parser('xk3190_eq_reversed')
    a = shapes(p, encode_xk3190_eq(1.234, 3, True) + encode_xk3190_eq(-7.5, 3, True) + b'=')
    assert a[0] == a[1]
    b = shapes(p, encode_xk3190_eq(1.23, 2, True) + b'=')
    assert b[0] != a[0]


# ---- TemplateLock -------------------------------------------------------------------------

def test_template_is_learned_from_frames_in_a_row_only():
    lock = TemplateLock(frames_to_learn=3)
    assert [lock.check('A') for _ in range(4)] == [False, False, True, True]
    # a new layout needs three in a row: one good frame in between starts it again
    assert [lock.check(s) for s in 'BBABB'] == [False, False, True, False, False]
    lock.interrupt()                          # a malformed frame, too
    assert [lock.check('B') for _ in range(3)] == [False, False, True]
    assert lock.learned == ['A', 'B'] and lock.check('A')


def test_template_keeps_a_few_layouts():
    lock = TemplateLock(frames_to_learn=1, capacity=2)
    for shape in 'ABC':
        assert lock.check(shape)
    assert lock.learned == ['B', 'C']
    lock.reset()
    assert not lock.locked


# ---- JumpCheck ----------------------------------------------------------------------------

def test_reading_must_agree_with_the_frames_before_it():
    check = JumpCheck(max_rate_n_s=100.0)
    # 0.2 N in 10 ms is within 100 N/s: after the start two frames must agree
    assert [check.check(v, 0.01 * i) for i, v in enumerate([1.0, 1.2, 1.25, 1.3])] == \
        [False, False, True, True]
    assert not check.check(9.0, 0.04)          # 7.7 N in 10 ms: a jump, held
    assert not check.check(1.3, 0.05)          # disagrees with the jump: held too
    assert not check.check(1.4, 0.06)          # one agrees ...
    assert check.check(1.45, 0.07)             # ... two do
    assert not check.check(20.0, 0.08)         # a real step ...
    assert not check.check(20.3, 0.09)
    assert check.check(20.4, 0.10)             # ... confirmed by the next two frames
    twice = JumpCheck(max_rate_n_s=100.0, after_jump=1)
    assert [twice.check(v, 0.01 * i) for i, v in enumerate([1.0, 1.1, 9.0, 9.1])] == \
        [False, True, False, True]


def test_allowed_jump_grows_with_time_and_resolution():
    check = JumpCheck(max_rate_n_s=100.0, after_jump=1)
    assert check.bound_n(0.01, 0.0) == pytest.approx(1.0)
    assert check.bound_n(0.0, 0.05) == pytest.approx(0.1)       # two display counts
    check.check(0.0, 0.0)
    assert check.check(5.0, 0.06)              # 5 N after 60 ms is possible
    assert not check.check(-5.0, 0.07)


def test_overload_agrees_only_with_overload_of_the_same_sign():
    check = JumpCheck(max_rate_n_s=1e6)
    check.check(1.0, 0.0)
    assert not check.check(math.inf, 0.01)
    assert check.check(math.inf, 0.02)         # a second overload frame is enough
    assert not check.check(-math.inf, 0.03)
    assert not check.check(2.0, 0.04)
    assert not check.check(2.0, 0.05)
    assert check.check(2.0, 0.06)
    assert not check.check(math.nan, 0.07)


def test_changes_mode_publishes_only_a_value_sent_twice():
    check = JumpCheck(max_rate_n_s=100.0, confirm='changes')
    results = [check.check(v, 0.01 * i, 0.01) for i, v in
               enumerate([1.00, 1.00, 1.01, 1.01, 1.05, 1.01, 1.01, 9.0, 9.0, 9.1, 9.1])]
    # a value sent twice is a candidate; candidates follow the jump rule: the first one,
    # and one that jumps (9.0), wait for the next to agree
    assert results == [False, False, False, True, False, False, True,
                       False, False, False, True]
    with pytest.raises(ValueError, match='confirm'):
        JumpCheck(1.0, confirm='sometimes')


# ---- ReadingGate and helpers -------------------------------------------------------------

def test_gate_counts_rejected_layouts_and_held_jumps():
    gate = ReadingGate(frames_to_learn=3, max_rate_n_s=100.0)
    parser = AsciiLineParser()
    good = [f for f in parser.feed(b''.join(encode_ascii_line(v, 'N', 3) for v in
                                            (1.0, 1.001, 1.002, 1.003, 1.004)))]
    offered = [gate.offer(f, f.value, 0.01 * i, 0.001) for i, f in enumerate(good)]
    # three to learn the layout; from the third on, three frames must agree
    assert offered == [False, False, False, False, True]
    assert (gate.rejected, gate.held) == (0, 0)          # learning is not rejecting
    (lost_unit,) = parser.feed(b'ST,GS,+  1.005\r\n')
    assert not gate.offer(lost_unit, lost_unit.value * KG, 0.06, 0.001)
    assert gate.rejected == 1 and 'layout' in gate.reason
    (jump,) = parser.feed(encode_ascii_line(9.0, 'N', 3))
    assert not gate.offer(jump, 9.0, 0.07, 0.001)
    assert gate.held == 1 and 'agree' in gate.reason
    (overload,) = parser.feed(encode_ascii_line(0.0, 'N', 3, overload=True))
    assert overload.overload and overload.shape == ''
    assert not gate.offer(overload, math.inf, 0.08, 0.0)   # a jump: waits for a second
    assert gate.offer(overload, math.inf, 0.09, 0.0)


def test_frame_force_and_wire_clock():
    assert frame_force(Frame(1.5, 'kg', decimals=3), 'N') == \
        pytest.approx((1.5 * KG, 0.001 * KG))
    assert frame_force(Frame(1.5, decimals=2), 'N') == pytest.approx((1.5, 0.01))
    assert frame_force(Frame(math.inf, overload=True), 'kg') == (math.inf, 0.0)
    clock = WireClock(char_s=0.001)
    # three 10-byte frames read at once were sent 10 ms apart
    assert [clock.stamp(10, 5.0) for _ in range(3)] == pytest.approx([5.0, 5.01, 5.02])
    assert clock.stamp(10, 6.0) == 6.0

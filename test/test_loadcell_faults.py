"""Load-cell frames damaged at the byte level never become a wrong tension (issue 9, item 5).

A wrong reading is one the display never sent. The fault injector
(scan_ros/hardware/loadcell/faults.py) damages byte streams knowing only what frames of
a format are made of; the truth is what the emulator sent. The full run (10^5 frames per
fault kind and display) is bench/bench_tension_faults.py; here fewer frames, same code.
"""

from __future__ import annotations

import random
import time

import pytest

from scan_ros.hardware.loadcell.config import SerialTensionConfig
from scan_ros.hardware.loadcell.emulator import LoadCellEmulator, SettableTensionSource
from scan_ros.hardware.loadcell.faults import (
    DISPLAYS,
    FAULT_KINDS,
    Display,
    FaultInjector,
    run_faults,
)
from scan_ros.hardware.loadcell.serial_sensor import SerialTensionSensor
from scan_ros.hardware.loadcell.units import to_newtons

CHECKSUMMED = {'ascii_a12e', 'xk3190_stx', 'modbus_int32', 'modbus_float32'}
# a flipped bit that turns one digit into another is undetectable without a checksum,
# except by a display that sends every value twice (confirm: changes)
UNDETECTABLE = {'bit_flips', 'mixed'}


def collect(sensor, seconds):
    readings = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        readings += sensor.poll(0.05)
    return readings


# ---- the byte-exact cases of the issue, through the pyserial sensor ------------------------

@pytest.mark.parametrize('fmt, unit, value, faults', [
    # st_gs display in N, tension_node's unit kg: a frame without its unit read 12.1 N
    ('ascii_line', 'N', -1.234, [b'ST,GS,-  1.234\r\n',          # unit cut off
                                 b'ST,GS,-  1.4N\r\n',            # two digits lost
                                 b'\r\n9\r\n', b'\r\n5\r\n0\r\n',  # lone digits
                                 b'ST,GS,   1.234N\r\n',          # a blank for the sign
                                 b'ST,GS,-  1.2  N\r\n']),        # cut short and padded
    ('xk3190_eq', 'kg', -1.234, [b'=-001.2  ', b'=-0012.3 ', b'=-01.234']),
    ('xk3190_eq_reversed', 'kg', -1.234, [b'=432.100 ', b'=43.1000-', b'=432.1000-']),
])
def test_byte_exact_faults_give_no_wrong_reading(fmt, unit, value, faults):
    source = SettableTensionSource({'cable_a': to_newtons(value, unit)})
    emu = LoadCellEmulator(source, 'cable_a', fmt=fmt, unit=unit, rate_hz=100.0).start()
    sensor = SerialTensionSensor(SerialTensionConfig(
        channels=['cable_a'], ports=[emu.path], format=fmt, unit='kg', scale=[1.0],
        offset_n=[0.0]))
    try:
        sensor.open()
        readings = collect(sensor, 0.4)
        assert len(readings) >= 5
        for _ in range(3):
            for fault in faults:
                emu.inject(fault)
                readings += collect(sensor, 0.03)
        readings += collect(sensor, 0.2)
        truth = to_newtons(value, unit)
        wrong = [r.tension_n for r in readings if abs(r.tension_n - truth) > 0.011]
        assert wrong == []
        assert sensor.stats.rejected + sensor.stats.malformed >= len(faults)
        assert sensor.channel_status('cable_a')['rejected'] == sensor.stats.rejected
    finally:
        sensor.close()
        emu.stop()


# ---- the fault injector, every kind and display -------------------------------------------

@pytest.mark.parametrize('display', DISPLAYS, ids=lambda d: d.name)
def test_fault_injection_every_kind(display):
    for kind in FAULT_KINDS:
        run = run_faults(display, kind, 1500, seed=3, burst_every=500)
        if run.frames == 0:                      # a text-only fault on Modbus
            continue
        assert run.faulted > 0, kind
        if kind in UNDETECTABLE and display.name not in CHECKSUMMED:
            assert run.wrong <= 0.06 * run.frames, (kind, run.examples)
        else:
            assert run.wrong == 0, (kind, run.examples)
        if kind != 'burst':
            assert run.published_share > 0.5, kind       # the checks cost little
    assert run.malformed + run.rejected + run.held > 0


@pytest.mark.parametrize('display', [d for d in DISPLAYS if d.name not in CHECKSUMMED],
                         ids=lambda d: d.name)
def test_flipped_bits_need_a_display_that_repeats_itself(display):
    jumps = run_faults(display, 'bit_flips', 3000, seed=4)
    changes = run_faults(display, 'bit_flips', 3000, seed=4, confirm='changes', repeat=2)
    assert jumps.wrong > 0                  # the limit of a format without a checksum
    assert changes.wrong <= 0.001 * changes.frames < jumps.wrong
    assert changes.published_share > 0.4   # every value, one frame later


def test_injector_damages_bytes_only():
    display = Display('t', 'ascii_line', unit='N', style='status')
    frame, shown = display.frame(1.5)
    assert frame == b'ST,GS,+  1.500N\r\n' and shown == 1.5
    rng = random.Random(0)
    lost_unit = FaultInjector('lost_unit', display, rng, rate=1.0)
    assert lost_unit.damage(0, frame) == b'ST,GS,+  1.500\r\n'
    sign = FaultInjector('space_sign', display, rng, rate=1.0)
    assert sign.damage(0, frame) == b'ST,GS,   1.500N\r\n'
    flips = FaultInjector('bit_flips', display, rng, rate=1.0)
    damaged = flips.damage(0, frame)
    assert len(damaged) == len(frame)
    assert sum(bin(a ^ b).count('1') for a, b in zip(damaged, frame, strict=True)) == 1
    with pytest.raises(ValueError):
        FaultInjector('gremlins', display, rng)


# ---- end to end: a damaged stream on a pty --------------------------------------------------

def test_damaged_stream_on_a_pty_gives_only_values_the_display_sent():
    display = Display('status', 'ascii_line', unit='N', decimals=3, style='status')
    injector = FaultInjector('mixed', display, random.Random(5), rate=0.15, mix=(
        'garbage', 'ascii_noise', 'truncation', 'dropped_bytes', 'duplicated_bytes',
        'lost_unit', 'lost_digits', 'padded', 'space_sign'))
    injector.learn_alphabet([display.frame(v)[0] for v in (-1.0, 2.345, 12.5)])
    source = SettableTensionSource({'cable_a': -1.234})
    emu = LoadCellEmulator(source, 'cable_a', fmt='ascii_line', unit='N', rate_hz=200.0,
                           damage=injector.damage).start()
    sensor = SerialTensionSensor(SerialTensionConfig(
        channels=['cable_a'], ports=[emu.path], unit='kg', scale=[1.0], offset_n=[0.0]))
    try:
        sensor.open()
        readings = []
        for level in (-1.234, 0.5, 3.25, 12.0, 2.0):
            source.set('cable_a', level)
            readings += collect(sensor, 0.5)
        sent = set(emu.sent_values)
        wrong = [r.tension_n for r in readings
                 if not any(abs(r.tension_n - v) < 5e-4 for v in sent)]
        assert injector.faulted > 50
        assert wrong == []
        assert len({round(r.tension_n, 3) for r in readings}) == 5    # every level read
        assert sensor.stats.rejected > 0
    finally:
        sensor.close()
        emu.stop()

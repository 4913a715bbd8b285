"""Bench mistakes with the load cells get one line naming the likely cause (issue 9, item 7)."""

from __future__ import annotations

import os
import time

import pytest

from scan_ros.config import ConfigError
from scan_ros.hardware.loadcell.config import SerialTensionConfig
from scan_ros.hardware.loadcell.diagnosis import LinkWindow, link_problem, text_fraction
from scan_ros.hardware.loadcell.emulator import LoadCellEmulator, SettableTensionSource
from scan_ros.hardware.loadcell.serial_sensor import SerialTensionSensor


def window(data: bytes = b'', **counts) -> LinkWindow:
    w = LinkWindow(**counts)
    w.add_bytes(data)
    return w


# ---- the rules, one by one -----------------------------------------------------------------

def test_readings_mean_no_problem():
    assert link_problem('ascii_line', 'p', window(b'\xff' * 50, readings=1), 1.0) is None


def test_text_that_does_not_parse_points_at_the_format():
    problem = link_problem('xk3190_stx', '/dev/ttyUSB1', window(b'ST,GS,+  1.234kg\r\n' * 5),
                           1.0)
    assert problem.kind == 'text_no_format'
    assert 'bytes arriving, none parse as xk3190_stx: wrong format or baud?' in problem.message
    assert 'ST,GS,+  1.234kg\\r\\n' in problem.message and '\n' not in problem.message
    assert 'tension_probe --port /dev/ttyUSB1' in problem.message


def test_bytes_that_are_not_text_point_at_the_baud_rate():
    problem = link_problem('ascii_line', 'p', window(bytes(range(128, 228))), 1.0)
    assert problem.kind == 'garbage' and 'baud rate' in problem.message
    assert text_fraction(b'ab\x00\xff') == 0.5


def test_silence_and_frames_that_never_make_a_reading():
    assert link_problem('xk3190_eq', 'p', window(), 2.0).kind == 'silent'
    parsed = window(b'=000.3000' * 20, frames=20)
    assert link_problem('xk3190_eq', 'p', parsed, 1.0, 'layout changes').kind == 'layout'
    assert link_problem('xk3190_eq', 'p', parsed, 1.0, learning_frames=20) is None


def test_modbus_rules():
    stream = window(b'ST,GS,+  1.234kg\r\n' * 5, requests=20)
    assert link_problem('modbus_rtu', 'p', stream, 1.0).kind == 'modbus_noise'
    assert 'streaming display' in link_problem('modbus_rtu', 'p', stream, 1.0).message
    assert link_problem('modbus_rtu', 'p', window(requests=20), 1.0).kind == 'modbus_silent'
    assert link_problem('modbus_rtu', 'p', window(b'\x01\x83\x02\xc0\xf1', replies=1,
                                                 requests=1), 1.0) is None


# ---- against the emulator: the mistakes of the issue --------------------------------------

def problem_after(emu, seconds=2.5, **config):
    config = dict(channels=['cable_a'], ports=[emu.path], scale=[1.0], offset_n=[0.0],
                  modbus_slave_ids=[1], modbus_registers=[0], **config)
    sensor = SerialTensionSensor(SerialTensionConfig(**config))
    try:
        sensor.open()
        readings = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            readings += sensor.poll(0.05)
            if sensor.channel_status('cable_a')['problem']:
                break
        return readings, sensor.channel_status('cable_a')
    finally:
        sensor.close()


@pytest.fixture
def display():
    made = []

    def make(**kwargs):
        source = SettableTensionSource({'cable_a': 3.0})
        emu = LoadCellEmulator(source, kwargs.pop('channel', 'cable_a'), **kwargs).start()
        made.append(emu)
        return emu
    yield make
    for emu in made:
        emu.stop()


def test_wrong_baud_rate(display):
    emu = display(fmt='xk3190_stx', baud=9600, rate_hz=30.0)
    readings, status = problem_after(emu, format='xk3190_stx', baud=4800)
    assert readings == []
    assert status['problem_kind'] == 'garbage'
    assert 'none parse as xk3190_stx: wrong format or baud?' in status['problem']
    readings, status = problem_after(emu, seconds=1.0, format='xk3190_stx', baud=9600)
    assert readings and status['problem'] == ''


def test_wrong_format(display):
    emu = display(fmt='ascii_line', rate_hz=50.0)
    readings, status = problem_after(emu, format='xk3190_stx')
    assert readings == [] and status['problem_kind'] == 'text_no_format'
    assert 'none parse as xk3190_stx' in status['problem']


def test_modbus_pointed_at_a_streaming_display(display):
    emu = display(fmt='xk3190_eq_reversed', rate_hz=50.0)
    readings, status = problem_after(emu, format='modbus_rtu')
    assert readings == [] and status['problem_kind'] == 'modbus_noise'


def test_silent_port(display):
    emu = display(fmt='modbus_rtu', channel=None, slaves={7: {0: 'cable_a'}})
    _, status = problem_after(emu, format='modbus_rtu', response_timeout_s=0.02)
    assert status['problem_kind'] == 'modbus_silent'        # slave 1 is not on the bus


def test_same_port_for_two_channels_is_refused(tmp_path):
    with pytest.raises(ConfigError, match='given for both cable_a and cable_b') as info:
        SerialTensionSensor(SerialTensionConfig(ports=['/dev/ttyUSB1', '/dev/ttyUSB1']))
    assert '\n' not in str(info.value)
    link = tmp_path / 'usb-display-if00'
    os.symlink('/dev/ttyUSB1', link)
    with pytest.raises(ConfigError, match='/dev/ttyUSB1 and .*usb-display-if00'):
        SerialTensionSensor(SerialTensionConfig(ports=['/dev/ttyUSB1', str(link)]))
    # Modbus slaves do share a bus
    SerialTensionSensor(SerialTensionConfig(ports=['/dev/ttyUSB1', '/dev/ttyUSB1'],
                                            format='modbus_rtu'))

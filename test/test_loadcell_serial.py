"""The pyserial load-cell sensor against the display emulator on pseudo-terminals."""

from __future__ import annotations

import math
import os
import time

import pytest

from scan_ros.config import ConfigError
from scan_ros.hardware.interfaces import DeviceError, PortLostError
from scan_ros.hardware.loadcell.config import SerialTensionConfig
from scan_ros.hardware.loadcell.emulator import LoadCellEmulator, SettableTensionSource
from scan_ros.hardware.loadcell.parsers import RegisterFormat
from scan_ros.hardware.loadcell.serial_sensor import SerialTensionSensor

KG = 9.80665


def collect(sensor, timeout_s=2.0, until=None):
    """Poll until ``until(readings)`` is true (or, without it, for ``timeout_s``)."""
    readings = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        readings += sensor.poll(0.05)
        if until is not None and until(readings):
            break
    return readings


def values(readings, channel):
    return [r.tension_n for r in readings if r.channel == channel]


def count_of(channel, n):
    return lambda readings: len(values(readings, channel)) >= n


@pytest.fixture
def source():
    return SettableTensionSource({'cable_a': 3.0, 'cable_b': 1.5})


@pytest.fixture
def emulators():
    started = []

    def make(*args, **kwargs):
        emu = LoadCellEmulator(*args, **kwargs).start()
        started.append(emu)
        return emu
    yield make
    for emu in started:
        emu.stop()


@pytest.fixture
def sensors():
    made = []

    def make(**kwargs):
        kwargs.setdefault('reconnect_min_s', 0.05)
        kwargs.setdefault('reconnect_max_s', 0.2)
        sensor = SerialTensionSensor(SerialTensionConfig(**kwargs))
        made.append(sensor)
        return sensor
    yield make
    for sensor in made:
        sensor.close()


CONTINUOUS = [
    dict(fmt='ascii_line'),
    dict(fmt='ascii_line', ascii_style='a12e'),
    dict(fmt='ascii_line', ascii_style='plain', checksum=True, unit='N', decimals=2),
    dict(fmt='xk3190_stx'),
    dict(fmt='xk3190_eq_reversed'),
    dict(fmt='xk3190_eq'),
]


@pytest.mark.parametrize('display', CONTINUOUS, ids=lambda d: '-'.join(map(str, d.values())))
def test_continuous_formats_end_to_end(display, source, emulators, sensors):
    display = dict(display)
    emu = emulators(source, 'cable_a', rate_hz=100.0, **display)
    checksum = 'xor_hex' if display.get('checksum') or display.get('ascii_style') == 'a12e' \
        else 'none'
    sensor = sensors(channels=['cable_a'], ports=[emu.path], format=display['fmt'],
                     checksum=checksum, unit=display.get('unit', 'kg'), scale=[1.0],
                     offset_n=[0.0])
    sensor.open()
    readings = collect(sensor, until=count_of('cable_a', 5))
    assert len(readings) >= 5
    resolution = 10 ** -display.get('decimals', 3) * (KG if display.get('unit', 'kg') == 'kg'
                                                      else 1.0)
    assert values(readings, 'cable_a')[-1] == pytest.approx(3.0, abs=resolution)
    assert abs(readings[-1].stamp_s - time.time()) < 1.0
    source.set('cable_a', -0.75)
    readings = collect(sensor, until=lambda rs: rs and abs(rs[-1].tension_n + 0.75) < 0.02)
    assert readings[-1].tension_n == pytest.approx(-0.75, abs=resolution)
    stats = sensor.stats
    assert stats.frames >= 6
    assert (stats.malformed, stats.checksum_failures, stats.timeouts) == (0, 0, 0)


def test_two_displays_two_ports_with_calibration(source, emulators, sensors):
    a = emulators(source, 'cable_a', fmt='ascii_line', rate_hz=100.0)
    b = emulators(source, 'cable_b', fmt='xk3190_stx', rate_hz=100.0, unit='N')
    with pytest.raises(ConfigError, match='one port per channel'):
        SerialTensionSensor(SerialTensionConfig(ports=[a.path], format='ascii_line'))
    # ascii frames name their unit (kg); the STX frames do not, so the configured unit (N)
    # would be wrong for a but is right for b
    sensor = sensors(ports=[a.path, b.path], format='xk3190_stx', unit='N',
                     scale=[1.0, 2.0], offset_n=[0.0, 0.25])
    sensor.open()
    readings = collect(sensor, until=lambda rs: count_of('cable_b', 3)(rs))
    assert values(readings, 'cable_b')[-1] == pytest.approx(2.0 * 1.5 + 0.25, abs=0.01)
    # port a streams ascii while the sensor expects STX frames: counted, never raised
    assert sensor.channel_stats('cable_a').malformed >= 1
    assert sensor.channel_stats('cable_b').malformed == 0
    sensor.set_calibration('cable_b', 1.0, 0.0)
    readings = collect(sensor, until=lambda rs: rs and values(rs, 'cable_b')
                       and abs(values(rs, 'cable_b')[-1] - 1.5) < 0.01)
    assert values(readings, 'cable_b')[-1] == pytest.approx(1.5, abs=0.01)


def test_modbus_multidrop_bus(source, emulators, sensors, tmp_path):
    fmt = RegisterFormat('float32', 'CDAB')
    source.set('cable_c', 0.8)
    bus = emulators(source, fmt='modbus_rtu', unit='N', register_format=fmt,
                    slaves={1: {0: 'cable_a', 2: 'cable_c'}, 7: {0: 'cable_b'}},
                    link_path=str(tmp_path / 'rs485'))
    sensor = sensors(channels=['cable_a', 'cable_b', 'cable_c'], ports=[bus.path],
                     format='modbus_rtu', unit='N', scale=[1.0] * 3, offset_n=[0.0] * 3,
                     modbus_slave_ids=[1, 7, 1], modbus_registers=[0, 0, 2],
                     modbus_value_type='float32', modbus_word_order='CDAB',
                     poll_hz=50.0, response_timeout_s=0.5)
    sensor.open()
    readings = collect(sensor, timeout_s=10.0, until=lambda rs: all(count_of(c, 3)(rs)
                                                    for c in ('cable_a', 'cable_b', 'cable_c')))
    assert values(readings, 'cable_a')[-1] == pytest.approx(3.0, abs=1e-5)
    assert values(readings, 'cable_b')[-1] == pytest.approx(1.5, abs=1e-5)
    assert values(readings, 'cable_c')[-1] == pytest.approx(0.8, abs=1e-5)
    assert bus.requests >= 9 and sensor.stats.timeouts == 0

    # a silent slave: timeouts on its channel, the others keep reading
    bus.mute(7)
    readings = collect(sensor, timeout_s=10.0,
                       until=lambda rs: sensor.channel_stats('cable_b').timeouts >= 2
                       and count_of('cable_a', 3)(rs))
    assert sensor.channel_stats('cable_b').timeouts >= 2
    assert sensor.channel_stats('cable_a').timeouts == 0
    assert 'no reply from slave 7' in sensor.channel_status('cable_b')['last_error']
    bus.mute(7, False)

    # corrupted replies: CRC failures and truncation are counted, polling goes on
    bus.corrupt_next(2, 'checksum')
    bus.corrupt_next(1, 'partial')
    collect(sensor, timeout_s=10.0, until=lambda rs: sensor.stats.checksum_failures >= 2
            and sensor.stats.timeouts >= 3)
    assert sensor.stats.checksum_failures == 2
    readings = collect(sensor, timeout_s=10.0, until=count_of('cable_b', 2))
    assert values(readings, 'cable_b')[-1] == pytest.approx(1.5, abs=1e-5)


def test_modbus_int32_exception_reply_and_one_port_per_display(source, emulators, sensors):
    fmt = RegisterFormat('int32', 'ABCD', 2)
    a = emulators(source, fmt='modbus_rtu', unit='kg', decimals=2, register_format=fmt,
                  slaves={1: {0: 'cable_a'}}, functions=(4,))
    b = emulators(source, fmt='modbus_rtu', unit='kg', decimals=2, register_format=fmt,
                  slaves={1: {0: 'cable_b'}}, functions=(4,))
    sensor = sensors(ports=[a.path, b.path], format='modbus_rtu', unit='kg',
                     modbus_slave_ids=[1, 1], modbus_registers=[0, 10], modbus_function=4,
                     poll_hz=50.0)
    sensor.open()
    readings = collect(sensor, until=lambda rs: count_of('cable_a', 3)(rs)
                       and sensor.channel_stats('cable_b').malformed >= 2)
    assert values(readings, 'cable_a')[-1] == pytest.approx(round(3.0 / KG, 2) * KG)
    # register 10 does not exist on b: exception replies, counted as malformed
    assert values(readings, 'cable_b') == []
    assert 'exception 2' in sensor.channel_status('cable_b')['last_error']


def test_garbage_bad_checksums_partial_frames_and_flood(source, emulators, sensors):
    emu = emulators(source, 'cable_a', fmt='ascii_line', ascii_style='a12e', rate_hz=200.0)
    sensor = sensors(channels=['cable_a'], ports=[emu.path], checksum='xor_hex',
                     scale=[1.0], offset_n=[0.0])
    sensor.open()
    assert collect(sensor, until=count_of('cable_a', 3))
    emu.inject(b'\x00\xffnot a frame at all\r\n')
    emu.inject_garbage(300)
    emu.inject(b'\r\n')            # so the garbage does not swallow the next frame
    emu.corrupt_next(3, 'checksum')
    collect(sensor, until=lambda rs: sensor.stats.checksum_failures >= 3)
    emu.corrupt_next(2, 'partial')
    collect(sensor, timeout_s=0.2)
    stats = sensor.stats
    assert stats.checksum_failures >= 3
    assert stats.malformed >= 3
    emu.flood(0.4, garbage=True)
    start = time.monotonic()
    collect(sensor, timeout_s=0.5)
    assert time.monotonic() - start < 1.5          # poll kept its deadline under the flood
    assert sensor.stats.malformed > stats.malformed
    assert all(len(link.parser._buf) <= 128 for link in sensor._links)
    readings = collect(sensor, until=count_of('cable_a', 5))
    assert values(readings, 'cable_a')[-1] == pytest.approx(3.0, abs=0.01)


def test_flood_of_valid_frames(source, emulators, sensors):
    emu = emulators(source, 'cable_a', fmt='xk3190_eq_reversed', rate_hz=20.0)
    sensor = sensors(channels=['cable_a'], ports=[emu.path], format='xk3190_eq_reversed',
                     scale=[1.0], offset_n=[0.0])
    sensor.open()
    emu.flood(0.3, garbage=False)
    readings = collect(sensor, timeout_s=0.4)
    assert len(readings) > 200                      # far above the 20 Hz stream
    assert sensor.stats.malformed <= 2              # at most a frame cut at a chunk edge


def test_unplug_and_replug_at_a_stable_path(source, emulators, sensors, tmp_path):
    link = str(tmp_path / 'usb-AT8300-if00')
    emu = emulators(source, 'cable_a', fmt='xk3190_stx', rate_hz=100.0, link_path=link)
    sensor = sensors(channels=['cable_a'], ports=[link], format='xk3190_stx', scale=[1.0],
                     offset_n=[0.0])
    sensor.open()
    assert collect(sensor, until=count_of('cable_a', 3))

    emu.unplug()
    assert not os.path.exists(link)
    collect(sensor, until=lambda rs: sensor.channel_status('cable_a')['port_state'] == 'lost')
    status = sensor.channel_status('cable_a')
    assert status['port_state'] == 'lost'
    assert 'port lost' in status['last_error'] and '\n' not in status['last_error']
    assert collect(sensor, timeout_s=0.3) == []     # retries fail quietly while unplugged
    assert 'cannot open' in sensor.channel_status('cable_a')['last_error']

    source.set('cable_a', 2.0)
    emu.replug()
    assert emu.pty_path is not None and os.path.realpath(link) == emu.pty_path
    readings = collect(sensor, until=count_of('cable_a', 3))
    assert values(readings, 'cable_a')[-1] == pytest.approx(2.0, abs=0.01)
    assert sensor.channel_status('cable_a')['port_state'] == 'open'
    assert sensor.stats.reconnects == 1


def test_port_missing_at_start_then_appears(source, sensors, tmp_path):
    link = str(tmp_path / 'later')
    sensor = sensors(channels=['cable_a'], ports=[link], format='xk3190_eq',
                     scale=[1.0], offset_n=[0.0])
    with pytest.raises(PortLostError, match='cannot open') as info:
        sensor.open()
    assert '\n' not in str(info.value)
    assert collect(sensor, timeout_s=0.1) == []
    with LoadCellEmulator(source, 'cable_a', fmt='xk3190_eq', link_path=link, rate_hz=100.0):
        readings = collect(sensor, until=count_of('cable_a', 2))
        assert values(readings, 'cable_a')[-1] == pytest.approx(3.0, abs=0.01)
    assert sensor.stats.reconnects == 0             # first connection, not a reconnect


def test_silent_display_counts_timeouts(source, emulators, sensors):
    emu = emulators(source, 'cable_a', fmt='ascii_line', rate_hz=0.0)   # one frame, then quiet
    sensor = sensors(channels=['cable_a'], ports=[emu.path], scale=[1.0], offset_n=[0.0],
                     frame_timeout_s=0.05)
    sensor.open()
    collect(sensor, timeout_s=0.35)
    assert 3 <= sensor.stats.timeouts <= 8
    assert 'no frame' in sensor.channel_status('cable_a')['last_error']


def test_tare(source, emulators, sensors):
    emu = emulators(source, 'cable_a', fmt='ascii_line', unit='N', rate_hz=100.0)
    sensor = sensors(channels=['cable_a'], ports=[emu.path], scale=[1.0], offset_n=[0.0])
    with pytest.raises(DeviceError, match='no fresh reading'):
        sensor.tare()
    sensor.open()
    collect(sensor, until=count_of('cable_a', 2))
    sensor.tare(['cable_a'])
    readings = collect(sensor, until=count_of('cable_a', 2))
    assert values(readings, 'cable_a')[-1] == pytest.approx(0.0, abs=1e-9)
    source.set('cable_a', 4.0)
    readings = collect(sensor, until=lambda rs: rs and rs[-1].tension_n > 0.5)
    assert readings[-1].tension_n == pytest.approx(1.0, abs=1e-3)
    with pytest.raises(DeviceError, match='unknown channel'):
        sensor.tare(['cable_z'])


def test_overload_reads_infinite_and_refuses_tare(source, emulators, sensors):
    emu = emulators(source, 'cable_a', fmt='ascii_line', rate_hz=100.0, overload_n=2.0)
    sensor = sensors(channels=['cable_a'], ports=[emu.path], scale=[1.0], offset_n=[0.0])
    sensor.open()
    readings = collect(sensor, until=count_of('cable_a', 2))
    assert math.isinf(readings[-1].tension_n) and readings[-1].tension_n > 0
    with pytest.raises(DeviceError, match='overload'):
        sensor.tare()


@pytest.mark.parametrize('kwargs, message', [
    (dict(channels=[]), 'at least one channel'),
    (dict(channels=['a', 'a'], ports=['x', 'y']), 'unique'),
    (dict(scale=[1.0]), 'scale: needs one entry per channel'),
    (dict(format='modbus_rtu', ports=['x', 'y', 'z']), 'one bus port'),
    (dict(format='modbus_rtu', ports=['bus'], modbus_slave_ids=[1, 1]), 'used twice'),
    (dict(reconnect_min_s=2.0, reconnect_max_s=1.0), 'reconnect_max_s'),
])
def test_config_errors_are_one_line(kwargs, message):
    with pytest.raises(ConfigError, match=message) as info:
        SerialTensionSensor(SerialTensionConfig(**kwargs))
    assert '\n' not in str(info.value)


@pytest.mark.parametrize('display, reads', [
    (dict(fmt='ascii_line'), math.inf),
    (dict(fmt='ascii_line', ascii_style='a12e'), math.inf),
    (dict(fmt='ascii_line', ascii_style='plain'), math.inf),
    (dict(fmt='modbus_rtu', register_format=RegisterFormat('float32', 'ABCD')), math.inf),
    (dict(fmt='modbus_rtu', register_format=RegisterFormat('int32', 'CDAB', 2)), math.inf),
    (dict(fmt='xk3190_stx'), None),            # no overload frame documented: silence
    (dict(fmt='xk3190_eq_reversed'), None),
], ids=lambda d: d.get('ascii_style', d.get('fmt')) if isinstance(d, dict) else str(d))
def test_overload_per_format_end_to_end(display, reads, source, emulators, sensors):
    display = dict(display)
    fmt = display.pop('fmt')
    modbus = fmt == 'modbus_rtu'
    kwargs = dict(slaves={1: {0: 'cable_a'}}) if modbus else dict(channel='cable_a')
    emu = emulators(source, fmt=fmt, rate_hz=100.0, overload_n=2.0, **kwargs, **display)
    rf = display.get('register_format', RegisterFormat())
    sensor = sensors(channels=['cable_a'], ports=[emu.path], format=fmt, scale=[1.0],
                     offset_n=[0.0], modbus_slave_ids=[1], modbus_registers=[0],
                     modbus_value_type=rf.value_type, modbus_word_order=rf.word_order,
                     checksum='xor_hex' if display.get('ascii_style') == 'a12e' else 'none',
                     poll_hz=50.0)
    sensor.open()
    readings = collect(sensor, timeout_s=1.3, until=None if reads is None
                       else count_of('cable_a', 3))
    if reads is None:
        assert readings == []
        assert 'no bytes' in sensor.channel_status('cable_a')['problem']
    else:
        assert len(readings) >= 3 and all(r.tension_n == reads for r in readings)
        assert sensor.channel_status('cable_a')['last_error'] == 'display reports overload'


def test_reading_stamps_never_make_a_reading_look_fresher_than_it_is():
    from scan_ros.hardware.loadcell.serial_sensor import reading_stamps
    # three 10-byte frames read at once at t = 10 s, 1 ms per byte: sent one after another
    assert reading_stamps(10.0, [10, 10, 10], 0.001) == pytest.approx([9.98, 9.99, 10.0])
    # a polled value was measured after its request: stamped then, however late it is read
    assert reading_stamps(10.0, [9], 0.001, request_wall_s=9.9) == [9.9]
    assert reading_stamps(10.0, [9], 0.001, request_wall_s=math.nan) == [10.0]


def test_frames_read_together_are_stamped_one_after_another(source, emulators, sensors):
    """A reader that wakes late gets a backlog of frames; only the newest is as fresh as
    the read (the servo node must not take a stale tension for a fresh one)."""
    from scan_ros.hardware.loadcell.emulator import encode_ascii_line
    emu = emulators(source, 'cable_a', rate_hz=0.2)
    sensor = sensors(channels=['cable_a'], ports=[emu.path], format='ascii_line', unit='kg',
                     scale=[1.0], offset_n=[0.0])
    sensor.open()
    collect(sensor, timeout_s=0.3)
    frame = encode_ascii_line(3.0 / KG, 'kg', 3)
    emu.inject(frame * 40)                 # 40 frames waiting when the reader next looks
    time.sleep(0.3)
    before = time.time()
    readings = sensor.poll(0.05)
    assert len(readings) >= 20
    char_s = 10 / 9600                     # 8N1 at 9600 baud: 10 bits a character
    gaps = [b.stamp_s - a.stamp_s for a, b in zip(readings, readings[1:], strict=False)]
    assert min(gaps) > 0.5 * len(frame) * char_s
    assert readings[-1].stamp_s >= before and readings[0].stamp_s < before - 0.3


def test_a_polled_reading_is_stamped_when_it_was_asked_for(source, emulators, sensors):
    emu = emulators(source, fmt='modbus_rtu', unit='N', register_format=RegisterFormat(),
                    slaves={1: {0: 'cable_a'}}, reply_delay_s=0.1)
    sensor = sensors(channels=['cable_a'], ports=[emu.path], format='modbus_rtu', unit='N',
                     scale=[1.0], offset_n=[0.0], modbus_slave_ids=[1], modbus_registers=[0],
                     poll_hz=5.0, response_timeout_s=0.5)
    sensor.open()
    seen = []
    deadline = time.monotonic() + 10.0
    while len(seen) < 3 and time.monotonic() < deadline:
        seen += [(r, time.time()) for r in sensor.poll(0.05)]
    assert len(seen) >= 3
    for reading, read_at in seen:
        assert read_at - reading.stamp_s >= 0.09       # the reply took 0.1 s to come

"""servo_scan against the emulated bus: both protocols, other baud rates and ids, modes,
several servos, a mixed bus, late replies, a silent port, ports that cannot be opened."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, port_handler

from scan_ros.cli import servo_scan
from scan_ros.hardware.dynamixel import scan
from scan_ros.hardware.dynamixel.bus import WaitingPortHandler
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator


@pytest.fixture(autouse=True)
def patient_scan(monkeypatch):
    """The scanner listens 2 x LATENCY_TIMER + 20 ms for late replies and confirms with the
    SDK's 2 x LATENCY_TIMER + 2 ms timeouts: patient enough here for an emulator thread
    that a loaded machine keeps off the CPU for a while (0.22 s, 0.2 s)."""
    monkeypatch.setattr(port_handler, 'LATENCY_TIMER', 100)


SERVO_KEYS = {'protocol', 'baud', 'id', 'model', 'model_name', 'firmware', 'mode',
              'limits_rad', 'torque', 'position_rad', 'errors'}


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = servo_scan.main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def scan_json(capsys, port: str, *args: str) -> tuple[int, dict]:
    code, out, _ = run(capsys, '--port', port, '--json', *args)
    return code, json.loads(out)


def by_id(result: dict) -> dict[int, dict]:
    return {s['id']: s for s in result['servos']}


def test_p1_at_a_non_default_baud_and_ids_with_wheel_mode(capsys):
    with DynamixelEmulator('1.0', (3, 17), baud_rate=115200) as emu:
        emu.set_mode(17, 'wheel')
        emu.write(3, 'torque_enable', 1)
        emu.inject(3, 'voltage')
        code, result = scan_json(capsys, emu.path, '--protocol', '1.0',
                                 '--baud', '1000000', '115200', '57600')
        assert code == 0
        assert emu.counters['write_instructions'] == 0
    servos = by_id(result)
    assert set(servos) == {3, 17}
    three, wheel = servos[3], servos[17]
    assert SERVO_KEYS <= set(three)
    assert (three['protocol'], three['baud'], three['model'], three['model_name']) == \
        (1.0, 115200, 29, 'MX-28')
    assert three['firmware'] == emu.read(3, 'firmware_version')
    assert three['mode'] == 'joint' and three['limits_rad'] == [0.0, 6.2817]
    assert three['torque'] is True and three['errors'] == ['input voltage out of range']
    assert three['position_rad'] == pytest.approx(3.1416, abs=0.002)
    assert three['voltage_v'] == 12.0 and three['temperature_c'] == 40.0
    assert three['warnings'] == []
    assert wheel['mode'] == 'wheel' and wheel['limits_rad'] == [0.0, 0.0]
    assert wheel['torque'] is False
    [warning] = wheel['warnings']
    assert 'CW/CCW Angle Limit (addr 6/8) are 0/0 = wheel mode' in warning
    assert result['scanned'] == {'bauds': [1000000, 115200, 57600], 'protocols': [1.0],
                                 'ids': [0, 31]}
    assert result['seconds'] > 0


def test_p2_with_velocity_mode_narrow_limits_and_high_ids(capsys):
    with DynamixelEmulator('2.0', (0, 5, 200), baud_rate=3000000) as emu:
        emu.set_mode(5, 'velocity')
        emu.write(200, 'max_position_limit', 3000)
        emu.inject(0, 'overload')
        code, result = scan_json(capsys, emu.path, '--protocol', '2.0', '--baud', '3000000',
                                 '--ids', '0-252')
        assert code == 0 and emu.counters['write_instructions'] == 0
    servos = by_id(result)
    assert set(servos) == {0, 5, 200}
    assert all(s['model'] == 30 and s['model_name'] == 'MX-28(2.0)' and s['baud'] == 3000000
               and s['protocol'] == 2.0 for s in servos.values())
    assert servos[0]['mode'] == 'position' and servos[0]['errors'] == ['overload']
    assert servos[5]['mode'] == 'velocity'
    assert 'Operating Mode (addr 11) is 1 = velocity mode' in servos[5]['warnings'][0]
    assert servos[200]['limits_rad'] == [0.0, pytest.approx(3000 * 2 * 3.14159265 / 4096,
                                                            abs=1e-4)]
    assert 'Min/Max Position Limit (addr 52/48) are 0/3000' in servos[200]['warnings'][0]


def test_default_scan_of_a_mixed_bus_finds_each_servo_once_at_its_own_rate(capsys):
    """Factory P1 servos at 57 600 and a P2 servo at 1 Mbit/s on one port."""
    p1 = DynamixelEmulator('1.0', (1, 2), baud_rate=57600)
    p2 = DynamixelEmulator('2.0', (4,), baud_rate=1000000)
    with p1.attach(p2):
        port = p1.path
        code, out, err = run(capsys, '--port', port)
        assert p1.counters['write_instructions'] == p2.counters['write_instructions'] == 0
    assert code == 0
    assert '3 servos on' in out
    assert 'id 1: protocol 1.0 at 57600 bit/s, MX-28 (model 29)' in out
    assert 'id 2: protocol 1.0 at 57600 bit/s, MX-28 (model 29)' in out
    assert 'id 4: protocol 2.0 at 1000000 bit/s, MX-28(2.0) (model 30)' in out
    assert out.count('\nid ') == 3                    # nobody answered at a wrong rate
    assert 'cannot tell' in out                       # two servos on one id
    # progress: one line per pass on stderr, 1 Mbit/s first
    passes = [line for line in err.splitlines() if line.startswith('servo_scan: protocol')]
    assert len(passes) == len(scan.scan_plan(scan.PROTOCOLS, None)) == 15
    assert passes[0].startswith('servo_scan: protocol 1.0 at 1000000 bit/s')
    blocks = out.split('servo_node parameters')[1]
    assert 'servo_node drives one protocol and baud rate' in blocks
    docs = [yaml.safe_load('/**/servo_node:' + part)
            for part in blocks.split('/**/servo_node:')[1:]]
    params = [d['/**/servo_node']['ros__parameters'] for d in docs]
    assert {'port': port, 'baud_rate': 57600, 'protocol': 1.0, 'servo_ids': [1, 2]} in params
    assert {'port': port, 'baud_rate': 1000000, 'protocol': 2.0, 'servo_ids': [4]} in params


def test_several_servos_and_a_servo_that_answers_late(capsys):
    """Replies later than the per-id wait (USB latency, a busy PC) are still found."""
    with DynamixelEmulator('1.0', (1, 2, 3, 4, 9), baud_rate=1000000) as emu:
        emu.extra_delay_s = 3 * scan.p1_ping_window_s(1000000)
        code, result = scan_json(capsys, emu.path, '--protocol', '1.0', '--baud', '1000000')
    assert code == 0
    assert sorted(by_id(result)) == [1, 2, 3, 4, 9]


def test_status_return_level_0_answers_ping_only_and_is_still_found(capsys):
    """dynamixel_sdk's P1 ping() also READs the model number, so it fails here."""
    with DynamixelEmulator('1.0', (6,), baud_rate=57600) as emu:
        emu.write(6, 'status_return_level', 0)
        port = WaitingPortHandler(emu.path)
        assert port.setBaudRate(57600)
        assert PacketHandler(1.0).ping(port, 6)[1] != COMM_SUCCESS
        port.closePort()
        code, result = scan_json(capsys, emu.path, '--protocol', '1.0', '--baud', '57600')
    assert code == 0
    [servo] = result['servos']
    assert servo['id'] == 6 and servo['model'] is None and servo['mode'] is None
    assert 'Status Return Level is 0' in servo['warnings'][0]


def test_status_return_level_1_is_read_and_flagged(capsys):
    with DynamixelEmulator('2.0', (1,), baud_rate=57600) as emu:
        emu.write(1, 'status_return_level', 1)
        code, result = scan_json(capsys, emu.path, '--protocol', '2.0', '--baud', '57600')
    assert code == 0
    [servo] = result['servos']
    assert servo['mode'] == 'position'
    assert any('Status Return Level (addr 68) is 1: servo_node needs 2' in w
               for w in servo['warnings'])


def test_a_silent_port_exits_1_and_says_what_was_tried(capsys):
    with DynamixelEmulator('1.0', (), baud_rate=57600) as emu:
        code, out, _ = run(capsys, '--port', emu.path, '--baud', '57600', '9600',
                           '--ids', '0-5')
        assert code == 1
        assert f'no servo answered on {emu.path}: protocols 1.0, 2.0 at 57600, 9600 bit/s, ' \
            'ids 0-5' in out
        assert 'cannot be reached through dynamixel_sdk' in out
        code, result = scan_json(capsys, emu.path, '--baud', '57600', '--ids', '0-5')
        assert code == 1 and result['servos'] == []
        assert result['scanned'] == {'bauds': [57600], 'protocols': [1.0, 2.0], 'ids': [0, 5]}


def test_a_port_lost_during_the_scan_is_one_line(capsys):
    with DynamixelEmulator('1.0', (1,), baud_rate=57600) as emu:
        def unplug_at_the_second_pass(line: str) -> None:
            if '(2/' in line:
                emu.unplug()
        scanner = scan.ServoScanner(emu.path, bauds=[1000000, 57600],
                                    progress=unplug_at_the_second_pass)
        with pytest.raises(scan.PortOpenError, match=f'^{emu.path}: ') as exc:
            scanner.run()
        assert '\n' not in str(exc.value)


def test_ids_above_the_protocol_2_range_only_ping_protocol_1(capsys):
    with DynamixelEmulator('1.0', (253,), baud_rate=1000000) as emu:
        code, result = scan_json(capsys, emu.path, '--baud', '1000000', '--ids', '253-253')
    assert code == 0 and [s['id'] for s in result['servos']] == [253]


def test_servos_at_a_baud_that_was_not_scanned_are_not_found(capsys):
    with DynamixelEmulator('1.0', (1,), baud_rate=57600) as emu:
        code, result = scan_json(capsys, emu.path, '--baud', '1000000', '115200')
    assert code == 1 and result['servos'] == []


@pytest.mark.parametrize('port_kind', ['missing', 'not_a_tty', 'directory'])
def test_a_port_that_cannot_be_opened_exits_2_with_one_line(capsys, tmp_path, port_kind):
    port = {'missing': str(tmp_path / 'ttyUSB9'), 'not_a_tty': os.devnull,
            'directory': str(tmp_path)}[port_kind]
    code, out, err = run(capsys, '--port', port)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert lines[-1].startswith(f'servo_scan: error: {port}: ')
    assert not [line for line in lines[:-1] if 'error' in line]


@pytest.mark.parametrize('args,says', [
    (['--port', 'x', '--ids', '5-2'], '--ids: need 0 <= A <= B'),
    (['--port', 'x', '--ids', 'all'], '--ids: expected A-B'),
    (['--port', 'x', '--baud', '250000'], 'not a rate dynamixel_sdk can set'),
    (['--port', 'x', '--protocol', '3.0'], 'invalid choice'),
    ([], 'the following arguments are required: --port')])
def test_bad_arguments_exit_2_with_one_line(capsys, args, says):
    code, out, err = run(capsys, *args)
    assert code == 2 and out == ''
    assert len(err.strip().splitlines()) == 1 and says in err


def test_stable_port_name_goes_into_the_yaml(tmp_path):
    target = tmp_path / 'ttyUSB0'
    target.write_text('')
    by_id_dir = tmp_path / 'by-id'
    by_id_dir.mkdir()
    (by_id_dir / 'usb-FTDI_USB__-__Serial_Converter_FT1-if00-port0').symlink_to(target)
    assert servo_scan.stable_name(str(target), str(by_id_dir)) == \
        str(by_id_dir / 'usb-FTDI_USB__-__Serial_Converter_FT1-if00-port0')
    assert servo_scan.stable_name(str(tmp_path / 'other'), str(by_id_dir)) is None


def test_the_plan_puts_1_mbps_first_and_only_rates_each_firmware_has():
    plan = scan.scan_plan(('1.0', '2.0'), None)
    assert plan[:2] == [(1000000, '1.0'), (1000000, '2.0')]
    assert plan[2:4] == [(57600, '1.0'), (57600, '2.0')]
    assert (19200, '2.0') not in plan and (4000000, '1.0') not in plan
    assert scan.scan_plan(('2.0',), [9600, 19200]) == [(9600, '2.0'), (19200, '2.0')]


def test_installed_as_a_console_script_that_runs_without_ros(tmp_path):
    """python -m scan_ros.cli.servo_scan imports no rclpy (the bench needs no ROS for it)."""
    code = ('import sys, runpy; sys.argv = ["servo_scan", "--port", sys.argv[1]]\n'
            'try:\n    runpy.run_module("scan_ros.cli.servo_scan", run_name="__main__")\n'
            'except SystemExit as e:\n'
            '    assert "rclpy" not in sys.modules, "imports rclpy"\n    raise\n')
    proc = subprocess.run([sys.executable, '-c', code, str(tmp_path / 'nothing')],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert 'no such port' in proc.stderr
    setup = open(os.path.join(os.path.dirname(__file__), '..', 'setup.py')).read()
    assert "'servo_scan = scan_ros.cli.servo_scan:main'" in setup

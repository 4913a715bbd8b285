"""servo_node as its own process (python -m ... --ros-args --params-file) against the emulator."""

from __future__ import annotations

import dataclasses
import signal
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from servo_testing import start_servo_node

from scan_ros import names
from scan_ros.config import load_section
from scan_ros.control.servo_loop import ServoNodeConfig
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator

ROOT = Path(__file__).resolve().parent.parent
_start = start_servo_node


def test_joint_states_arrive_and_sigint_turns_torque_off(ros_context, spin, tmp_path):
    link = str(tmp_path / 'usb-FTDI_U2D2')
    with DynamixelEmulator('1.0', (1, 2), link_path=link, return_delay_s=0.0) as emu:
        proc = _start({'port': link, 'protocol': 1.0, 'torque_on_start': True,
                       'rate_hz': 100.0}, tmp_path)
        try:
            probe = rclpy.create_node('process_probe', namespace=names.DEFAULT_NAMESPACE,
                                      context=ros_context)
            got: list[JointState] = []
            probe.create_subscription(JointState, names.SERVO_STATE, got.append,
                                      qos_profile_sensor_data)
            executor = SingleThreadedExecutor(context=ros_context)
            executor.add_node(probe)
            assert spin(executor, lambda: len(got) >= 10, 30.0), proc.stderr.read() \
                if proc.poll() is not None else 'no joint states'
            assert list(got[-1].name) == ['servo_a', 'servo_b']
            assert emu.read(1, 'torque_enable') == 1 and emu.read(2, 'torque_enable') == 1
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, err
        assert emu.read(1, 'torque_enable') == 0 and emu.read(2, 'torque_enable') == 0
        assert 'Traceback' not in err


def test_a_bad_parameter_file_is_a_one_line_error(tmp_path):
    proc = _start({'port': '/dev/null', 'baud_rate': 250000}, tmp_path)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == ['servo_node: error: baud_rate: 250000 is not a rate dynamixel_sdk supports '
                     '(9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, '
                     '921600, 1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000)']


@pytest.mark.parametrize('name', ['real_rig.yaml', 'sim_rig.yaml'])
def test_shipped_config_sections_load(name):
    cfg = load_section(ServoNodeConfig, ROOT / 'config' / name, 'servo_node')
    cfg.check()
    assert cfg.tension_limit_n == 10.0 and cfg.require_tension


def test_every_parameter_is_in_the_interface_table():
    text = (ROOT / 'docs' / 'interfaces.md').read_text()
    section = text[text.index('### servo_node'):]
    for f in dataclasses.fields(ServoNodeConfig):
        assert f'| `{f.name}` |' in section, f.name

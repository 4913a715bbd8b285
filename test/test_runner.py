"""scan_ros.nodes.runner: how a node's end is reported."""

from __future__ import annotations

import signal

from scan_ros.nodes.runner import asks_for_help, report_failure
from scan_ros.stop_signals import StopSignals


def test_an_error_after_a_stop_signal_is_the_signals_doing(capsys):
    """A signal landing while rclpy's C++ layer converts a call's arguments comes out as a
    TypeError of that call: the node was stopped, it did not fail."""
    signals = StopSignals()
    signals.received = signal.SIGHUP
    err = TypeError("Unable to convert call argument '0' to Python object")
    assert report_failure('camera_node', err, signals) == 0
    assert capsys.readouterr().err.strip() == 'camera_node: SIGHUP: shutting down safely'


def test_an_error_without_a_signal_is_one_line_and_exit_1(capsys):
    err = RuntimeError('camera gone\nsecond line')
    assert report_failure('camera_node', err, StopSignals()) == 1
    out = capsys.readouterr().err.strip()
    assert out.startswith('camera_node: error: RuntimeError: camera gone') and '\n' not in out


def test_help_is_asked_for_before_the_ros_arguments_only():
    assert asks_for_help(['--help'])
    assert asks_for_help(['-h', '--ros-args', '-p', 'x:=1'])
    assert not asks_for_help(['--ros-args', '-p', 'help:=--help'])
    assert not asks_for_help([])

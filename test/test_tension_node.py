"""tension_node in-process (serial backend against the emulator, injected sensors) and as a
separate process started with a parameter file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from scan_ros import names
from scan_ros.config import ConfigError, config_path, load_section
from scan_ros.hardware.interfaces import TensionReading, TensionSensor, TensionStats
from scan_ros.hardware.loadcell.config import TensionNodeConfig
from scan_ros.hardware.loadcell.emulator import LoadCellEmulator, SettableTensionSource
from scan_ros.nodes.tension_node import TensionNode

KG = 9.80665


class Probe:
    """A node in the test that listens to tension_node and calls its services."""

    def __init__(self, context, executor) -> None:
        self.node = Node('probe', namespace=names.DEFAULT_NAMESPACE, context=context)
        self.executor = executor
        executor.add_node(self.node)
        self.tensions: list[JointState] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.node.create_subscription(JointState, names.TENSION, self.tensions.append,
                                      qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS,
                                      self.diagnostics.append, 10)
        self.tare = self.node.create_client(Trigger, names.TENSION_TARE)

    def latest(self, channel: str) -> float | None:
        for msg in reversed(self.tensions):
            if channel in msg.name:
                return msg.effort[list(msg.name).index(channel)]
        return None

    def status(self, task: str) -> DiagnosticStatus | None:
        for array in reversed(self.diagnostics):
            for st in array.status:
                if st.name == f'tension_node: {task}':
                    return st
        return None

    def call(self, client, request, spin, timeout_s=5.0):
        assert client.wait_for_service(timeout_sec=timeout_s)
        future = client.call_async(request)
        assert spin(self.executor, future.done, timeout_s)
        return future.result()


def kv(st: DiagnosticStatus) -> dict[str, str]:
    return {v.key: v.value for v in st.values}


def near(value, target, tol):
    return value is not None and abs(value - target) <= tol


@pytest.fixture
def rig(tmp_path):
    source = SettableTensionSource({'cable_a': 2.0, 'cable_b': 1.0})
    a = LoadCellEmulator(source, 'cable_a', fmt='ascii_line', rate_hz=50.0, unit='kg',
                         link_path=str(tmp_path / 'display_a')).start()
    b = LoadCellEmulator(source, 'cable_b', fmt='ascii_line', rate_hz=50.0, unit='N',
                         link_path=str(tmp_path / 'display_b')).start()
    yield source, a, b
    a.stop()
    b.stop()


def test_serial_backend_end_to_end(ros_context, spin, rig):
    source, a, b = rig
    executor = SingleThreadedExecutor(context=ros_context)
    node = TensionNode(context=ros_context, parameter_overrides=[
        Parameter('ports', value=[a.path, b.path]),
        Parameter('reconnect_min_s', value=0.05), Parameter('reconnect_max_s', value=0.2),
        Parameter('diagnostics_period_s', value=0.2), Parameter('stale_after_s', value=0.3)])
    executor.add_node(node)
    probe = Probe(ros_context, executor)
    try:
        assert spin(executor, lambda: near(probe.latest('cable_a'), 2.0, 0.01)
                    and near(probe.latest('cable_b'), 1.0, 0.01), 10.0)
        msg = probe.tensions[-1]
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert abs(stamp - time.time()) < 1.0
        assert set(msg.name) <= {'cable_a', 'cable_b'} and len(msg.effort) == len(msg.name)

        # diagnostics per channel
        assert spin(executor, lambda: probe.status('cable_a') is not None
                    and float(kv(probe.status('cable_a'))['rate_hz']) > 20.0, 5.0)
        values = kv(probe.status('cable_a'))
        assert values['port_state'] == 'open' and values['port'] == a.path
        assert probe.status('cable_a').level == DiagnosticStatus.OK
        for key in ('malformed', 'checksum_failures', 'timeouts', 'last_n', 'age_s'):
            assert key in values

        # tare: both channels read zero, then follow changes from there
        result = probe.call(probe.tare, Trigger.Request(), spin)
        assert result.success, result.message
        assert spin(executor, lambda: near(probe.latest('cable_a'), 0.0, 1e-6)
                    and near(probe.latest('cable_b'), 0.0, 1e-6), 5.0)
        source.set('cable_b', 1.5)
        assert spin(executor, lambda: near(probe.latest('cable_b'), 0.5, 0.01), 5.0)

        # garbage on a is counted in diagnostics, the node keeps publishing
        a.inject(b'#### line noise ####\r\n')
        assert spin(executor, lambda: probe.status('cable_a') is not None
                    and int(kv(probe.status('cable_a'))['malformed']) >= 1, 5.0)

        # run-time calibration through a parameter
        setter = probe.node.create_client(SetParameters, '/scan/tension_node/set_parameters')
        request = SetParameters.Request(parameters=[
            Parameter('scale', value=[1.0, 2.0]).to_parameter_msg()])
        assert probe.call(setter, request, spin).results[0].successful
        assert spin(executor, lambda: near(probe.latest('cable_b'), 2 * 1.5 - 1.0, 0.02), 5.0)
        request = SetParameters.Request(parameters=[
            Parameter('scale', value=[1.0]).to_parameter_msg()])
        assert not probe.call(setter, request, spin).results[0].successful
        request = SetParameters.Request(parameters=[
            Parameter('baud', value=115200).to_parameter_msg()])
        assert not probe.call(setter, request, spin).results[0].successful  # read-only

        # unplug a: ERROR for a, b unaffected; plug back: OK, one reconnect
        a.unplug()
        assert spin(executor, lambda: probe.status('cable_a') is not None
                    and probe.status('cable_a').level == DiagnosticStatus.ERROR, 5.0)
        assert 'port lost' in probe.status('cable_a').message \
            or 'cannot open' in probe.status('cable_a').message
        count = len(probe.tensions)
        assert spin(executor, lambda: len(probe.tensions) > count + 5, 5.0)
        assert probe.status('cable_b').level == DiagnosticStatus.OK
        a.replug()
        assert spin(executor, lambda: probe.status('cable_a').level == DiagnosticStatus.OK
                    and kv(probe.status('cable_a'))['reconnects'] == '1', 5.0)
        assert probe.status('backend').level == DiagnosticStatus.OK
    finally:
        node.destroy_node()
        probe.node.destroy_node()
        executor.shutdown()
    assert not node._thread.is_alive()


class FlakySensor(TensionSensor):
    """An injected (simulated) sensor whose poll sometimes raises."""

    def __init__(self) -> None:
        self.calls = 0
        self.opened = self.closed = False
        self.tared: list | None = None
        self._stats = TensionStats()

    @property
    def channels(self):
        return ['cable_a']

    @property
    def stats(self):
        return self._stats

    def open(self):
        self.opened = True

    def close(self):
        self.closed = True

    def poll(self, timeout_s):
        self.calls += 1
        time.sleep(min(timeout_s, 0.01))
        if self.calls % 3 == 0:
            raise RuntimeError('simulated backend hiccup\nsecond line')
        self._stats.frames += 1
        return [TensionReading('cable_a', 0.5 * self.calls, time.time())]

    def tare(self, channels=None):
        self.tared = channels


def test_injected_sensor_and_backend_errors(ros_context, spin):
    executor = SingleThreadedExecutor(context=ros_context)
    sensor = FlakySensor()
    node = TensionNode(sensor, context=ros_context, parameter_overrides=[
        Parameter('backend', value='sim'), Parameter('diagnostics_period_s', value=0.1)])
    executor.add_node(node)
    probe = Probe(ros_context, executor)
    try:
        assert sensor.opened
        assert spin(executor, lambda: len(probe.tensions) >= 5, 5.0)
        assert spin(executor, lambda: probe.status('backend') is not None
                    and int(kv(probe.status('backend'))['backend_errors']) >= 1, 5.0)
        assert kv(probe.status('backend'))['backend'] == 'sim'
        assert '\n' not in kv(probe.status('backend'))['last_backend_error']
        assert node._thread.is_alive()
        assert probe.call(probe.tare, Trigger.Request(), spin).success
        assert sensor.tared is None                   # all channels
    finally:
        node.destroy_node()
        probe.node.destroy_node()
        executor.shutdown()
    assert sensor.closed


def test_sim_backend_without_sensor_is_a_config_error(ros_context):
    with pytest.raises(ConfigError, match="backend 'sim' needs"):
        TensionNode(context=ros_context, parameter_overrides=[Parameter('backend', value='sim')])


def test_tare_refused_without_readings(ros_context, spin, tmp_path):
    executor = SingleThreadedExecutor(context=ros_context)
    node = TensionNode(context=ros_context, parameter_overrides=[
        Parameter('ports', value=[str(tmp_path / 'none_a'), str(tmp_path / 'none_b')]),
        Parameter('diagnostics_period_s', value=0.1)])
    executor.add_node(node)
    probe = Probe(ros_context, executor)
    try:
        result = probe.call(probe.tare, Trigger.Request(), spin)
        assert not result.success and 'no fresh reading' in result.message
        assert spin(executor, lambda: probe.status('cable_b') is not None, 5.0)
        assert probe.status('cable_b').level == DiagnosticStatus.ERROR
        assert 'cannot open' in probe.status('cable_b').message
    finally:
        node.destroy_node()
        probe.node.destroy_node()
        executor.shutdown()


# ---- separate process ----------------------------------------------------------------------

def _start_node(params_file) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'scan_ros.nodes.tension_node', '--ros-args',
         '--params-file', str(params_file)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=dict(os.environ), text=True)


def test_tension_node_process_with_params_file(ros_context, spin, tmp_path):
    source = SettableTensionSource({'cable_a': 1.25, 'cable_b': 0.5})
    bus = LoadCellEmulator(source, fmt='modbus_rtu', unit='N',
                           slaves={1: {0: 'cable_a'}, 2: {0: 'cable_b'}},
                           link_path=str(tmp_path / 'rs485')).start()
    params = tmp_path / 'rig.yaml'
    params.write_text(f"""/**/tension_node:
  ros__parameters:
    ports: ['{bus.path}']
    format: modbus_rtu
    unit: 'N'
    scale: [1.0, 1.0]
    modbus_slave_ids: [1, 2]
    modbus_registers: [0, 0]
    poll_hz: 30.0
    diagnostics_period_s: 0.2
""")
    proc = _start_node(params)
    executor = SingleThreadedExecutor(context=ros_context)
    probe = Probe(ros_context, executor)
    try:
        assert spin(executor, lambda: near(probe.latest('cable_a'), 1.25, 0.01)
                    and near(probe.latest('cable_b'), 0.5, 0.01), 20.0), proc.poll()
        assert probe.call(probe.tare, Trigger.Request(), spin, 10.0).success
        assert spin(executor, lambda: near(probe.latest('cable_a'), 0.0, 1e-6), 5.0)
        assert spin(executor, lambda: probe.status('cable_b') is not None, 5.0)
        assert kv(probe.status('cable_b'))['port'] == bus.path
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        probe.node.destroy_node()
        executor.shutdown()
        bus.stop()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err


def test_tension_node_process_bad_parameter_is_one_line(tmp_path):
    params = tmp_path / 'bad.yaml'
    for text, expected in [('format: morse', 'morse'), ("unit: N", "quote the value"),
                           ('scale: [1.0]', 'one entry per channel'),
                           ('baud: 9600.0', 'baud')]:
        params.write_text(f'/**/tension_node:\n  ros__parameters:\n    {text}\n')
        proc = _start_node(params)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 2, err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith('tension_node: '), err
        assert expected in lines[0]


# ---- shipped parameter files ---------------------------------------------------------------

@pytest.mark.parametrize('name, backend', [('real_rig.yaml', 'serial'), ('sim_rig.yaml', 'sim')])
def test_shipped_config_sections_load(name, backend):
    cfg = load_section(TensionNodeConfig, config_path(name), 'tension_node')
    assert cfg.backend == backend and cfg.channels == list(names.CABLE_NAMES)
    if backend == 'serial':
        cfg.validate()


def test_node_starts_from_real_rig_file_without_the_hardware():
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']),
               args=['--ros-args', '--params-file', str(config_path('real_rig.yaml'))])
    try:
        node = TensionNode(context=ctx, parameter_overrides=[
            Parameter('ports', value=['/nonexistent/a', '/nonexistent/b'])])
        try:
            assert node.cfg.format == 'ascii_line' and node.cfg.unit == 'kg'
            assert node.sensor.channel_status('cable_a')['port_state'] == 'lost'
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# ---- bench mistakes (issue 9, item 7) -------------------------------------------------------

def test_wrong_format_gives_one_line_and_diagnostics_while_running(ros_context, spin, tmp_path):
    source = SettableTensionSource({'cable_a': 1.0})
    display = LoadCellEmulator(source, 'cable_a', fmt='ascii_line', rate_hz=50.0,
                               link_path=str(tmp_path / 'display')).start()
    params = tmp_path / 'rig.yaml'
    params.write_text(f"""/**/tension_node:
  ros__parameters:
    channels: [cable_a]
    ports: ['{display.path}']
    format: xk3190_stx
    scale: [1.0]
    offset_n: [0.0]
    diagnostics_period_s: 0.2
""")
    proc = _start_node(params)
    executor = SingleThreadedExecutor(context=ros_context)
    probe = Probe(ros_context, executor)
    try:
        assert spin(executor, lambda: probe.status('cable_a') is not None
                    and probe.status('cable_a').level == DiagnosticStatus.ERROR, 20.0), \
            proc.poll()
        message = probe.status('cable_a').message
        assert 'bytes arriving, none parse as xk3190_stx: wrong format or baud?' in message
        assert kv(probe.status('cable_a'))['problem'] == message
        time.sleep(2.5)                        # more windows with the same cause
        assert proc.poll() is None             # the node keeps running
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        probe.node.destroy_node()
        executor.shutdown()
        display.stop()
    lines = [line for line in err.splitlines() if 'none parse as' in line]
    assert len(lines) == 1, err                # one line, not one per second
    assert 'cable_a' in lines[0] and 'Traceback' not in err


def test_same_port_for_both_channels_is_refused_at_start(tmp_path):
    params = tmp_path / 'twice.yaml'
    params.write_text('/**/tension_node:\n  ros__parameters:\n'
                      '    ports: [/dev/ttyUSB1, /dev/ttyUSB1]\n')
    proc = _start_node(params)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:                # a node that started after all
            proc.kill()
            proc.communicate()
    assert proc.returncode == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and 'given for both cable_a and cable_b' in lines[0], err

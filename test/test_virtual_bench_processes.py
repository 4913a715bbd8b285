"""servo_node and tension_node as separate processes against the virtual bench process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from scan_ros import names

pytestmark = pytest.mark.slow


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ))


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


@pytest.mark.parametrize('protocol', [1, 2])
def test_servo_pulls_and_tension_rises_across_processes(ros_context, spin, tmp_path, protocol):
    links = tmp_path / 'dev'
    world = tmp_path / 'world.yaml'
    world.write_text('sim:\n  ros__parameters:\n    cable_slack_m: [0.0, 0.02]\n'
                     'virtual_bench:\n  ros__parameters:\n    loadcell_rate_hz: 50.0\n')
    bench = _start('scan_ros.hardware.sim.virtual_bench', '--config', str(world),
                   '--link-dir', str(links), '--protocol', str(protocol))
    procs = [bench]
    try:
        line = bench.stdout.readline()
        assert line, bench.communicate(timeout=10)[1]
        ports = json.loads(line)['ports']
        assert ports == {'servo_bus': str(links / 'servo_bus'),
                         'cable_a': str(links / 'cable_a'), 'cable_b': str(links / 'cable_b')}
        params = tmp_path / 'nodes.yaml'
        params.write_text(f"""/**/servo_node:
  ros__parameters:
    backend: dynamixel
    port: {ports['servo_bus']}
    protocol: {float(protocol)}
    baud_rate: 1000000
    servo_ids: [1, 2]
    spool_radius_m: 0.01
/**/tension_node:
  ros__parameters:
    backend: serial
    ports: ['{ports['cable_a']}', '{ports['cable_b']}']
    format: ascii_line
    unit: kg
""")
        for node in ('servo_node', 'tension_node'):
            procs.append(_start(f'scan_ros.nodes.{node}', '--ros-args',
                                '--params-file', str(params)))

        probe = Node('probe', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
        tension: dict[str, float] = {}
        pulled: dict[str, float] = {}

        def on_tension(msg: JointState) -> None:
            tension.update(zip(msg.name, msg.effort, strict=False))

        def on_cable(msg: JointState) -> None:
            pulled.update(zip(msg.name, msg.position, strict=False))

        probe.create_subscription(JointState, names.TENSION, on_tension,
                                  qos_profile_sensor_data)
        probe.create_subscription(JointState, names.CABLE_STATE, on_cable,
                                  qos_profile_sensor_data)
        setpoint = probe.create_publisher(JointState, names.TENSION_SETPOINT, 10)
        torque = probe.create_client(SetBool, names.SERVO_TORQUE)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(probe)
        try:
            alive = lambda: all(p.poll() is None for p in procs)  # noqa: E731
            assert spin(executor, lambda: 'cable_a' in tension and 'cable_a' in pulled
                        or not alive(), 30.0) and alive(), [p.poll() for p in procs]
            assert abs(tension['cable_a']) < 0.05
            assert torque.wait_for_service(timeout_sec=10.0)
            future = torque.call_async(SetBool.Request(data=True))
            assert spin(executor, future.done, 10.0) and future.result().success, \
                future.result()
            msg = JointState(name=['cable_a'], effort=[1.5])
            assert spin(executor, lambda: setpoint.get_subscription_count() > 0, 10.0)
            setpoint.publish(msg)
            # the servo pulls through the emulated bus, the displays report the rise
            assert spin(executor, lambda: tension.get('cable_a', 0.0) > 1.0, 20.0), tension
            assert pulled['cable_a'] > 5e-4
            assert spin(executor, lambda: abs(tension['cable_a'] - 1.5) < 0.05, 10.0), tension
        finally:
            executor.shutdown()
            probe.destroy_node()
    finally:
        results = [_stop(p) for p in reversed(procs)]
    for code, err in results:
        assert code == 0, err
        assert 'Traceback' not in err, err
    assert not os.path.lexists(links / 'cable_a')

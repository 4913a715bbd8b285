"""experiment_node over ROS against a stand-in plant: services, recording, safe stop.

The stand-in answers the servo services and closes the tension loop with a first-order
lag, so these tests check the node's own wiring; test_experiment_sim.py runs the real
nodes on the simulated rig.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from geometry_msgs.msg import PointStamped, WrenchStamped
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.nodes.runner import SpinThread, stop_executor
from scan_ros.recording import read_run_info, read_steps


class Plant(Node):
    """Tension follows the setpoint with time constant tau; tip x = 5 mm/N * tension."""

    def __init__(self, context, tau_s=0.05):
        super().__init__('plant', namespace='scan', context=context)
        self.tau = tau_s
        self.setpoint = {c: 0.0 for c in names.CABLE_NAMES}
        self.tension = dict(self.setpoint)
        self.force = 0.0
        self.torque_calls = []
        self.torque_refused = ''        # a message: switching torque on is refused with it
        self.release_calls = 0
        self.setpoints_seen = []
        self.create_subscription(JointState, names.TENSION_SETPOINT, self._on_setpoint, 10)
        self.create_subscription(WrenchStamped, names.SIM_TIP_WRENCH, self._on_wrench, 10)
        self.tension_pub = self.create_publisher(JointState, names.TENSION,
                                                 qos_profile_sensor_data)
        self.tip_pub = self.create_publisher(PointStamped, names.CAMERA_TIP,
                                             qos_profile_sensor_data)
        self.model_pub = self.create_publisher(PointStamped, names.MODEL_TIP, 10)
        self.servo_pub = self.create_publisher(JointState, names.SERVO_STATE,
                                               qos_profile_sensor_data)
        self.create_service(SetBool, names.SERVO_TORQUE, self._on_torque)
        self.create_service(Trigger, names.SERVO_RELEASE, self._on_release)
        self.create_timer(0.02, self._step)

    def _on_setpoint(self, msg):
        for n, v in zip(msg.name, msg.effort, strict=True):
            self.setpoint[n] = v
        self.setpoints_seen.append(dict(zip(msg.name, msg.effort, strict=True)))

    def _on_wrench(self, msg):
        self.force = msg.wrench.force.x

    def _on_torque(self, request, response):
        self.torque_calls.append(request.data)
        response.success = not (request.data and self.torque_refused)
        response.message = self.torque_refused if request.data else ''
        return response

    def _on_release(self, request, response):
        self.release_calls += 1
        response.success = True
        return response

    def _step(self):
        k = 1 - math.exp(-0.02 / self.tau)
        for c in self.tension:
            self.tension[c] += k * (self.setpoint[c] - self.tension[c])
        self.tension_pub.publish(JointState(name=list(self.tension),
                                            effort=list(self.tension.values())))
        self.servo_pub.publish(JointState(name=['servo_a', 'servo_b'],
                                          position=[0.1 * v for v in self.tension.values()]))
        tip = PointStamped()
        tip.point.x = 0.005 * self.tension['cable_a'] + 0.05 * self.force
        tip.point.z = 0.043
        self.tip_pub.publish(tip)
        model = PointStamped()
        model.point.x = tip.point.x + 0.0003
        model.point.z = tip.point.z
        self.model_pub.publish(model)


@pytest.fixture
def rig(ros_context, tmp_path):
    from scan_ros.nodes.experiment_node import ExperimentNode

    def make(**params):
        values = {'output_dir': str(tmp_path), 'run_name': 'run', 'tension_max_n': 1.0,
                  'cycles': 1, 'settle_window_s': 0.15, 'min_dwell_s': 0.1,
                  'tip_tolerance_m': 1e-4, 'tension_tolerance_n': 0.02}
        values.update(params)
        overrides = [Parameter(k, value=v) for k, v in values.items()]
        node = ExperimentNode(context=ros_context, parameter_overrides=overrides)
        plant = Plant(ros_context)
        probe = Node('probe', namespace='scan', context=ros_context)
        status = []
        probe.create_subscription(String, names.EXPERIMENT_STATUS,
                                  lambda m: status.append(json.loads(m.data)), 10)
        ex = MultiThreadedExecutor(num_threads=4, context=ros_context)
        for n in (node, plant, probe):
            ex.add_node(n)
        thread = SpinThread(ex).start()
        made.append((ex, thread, node, plant, probe))
        return node, plant, probe, status

    made = []
    yield make
    for ex, thread, *nodes in made:
        thread.stop()
        assert stop_executor(ex) == []
        for n in nodes:
            n.destroy_node()


def strict_json(text: str):
    """json.loads that refuses NaN and Infinity, as strict parsers (JavaScript, Go) do."""
    def refuse(constant):
        raise ValueError(f'not JSON: {constant}')
    return json.loads(text, parse_constant=refuse)


def test_status_is_strict_json_with_null_eta_when_unknown(rig, ros_context):
    node, _plant, probe, _status = rig()
    raw = []
    probe.create_subscription(String, names.EXPERIMENT_STATUS, lambda m: raw.append(m.data), 10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not raw:
        time.sleep(0.02)
    assert raw, 'no experiment/status message'
    idle = strict_json(raw[-1])
    assert idle['state'] == 'idle' and idle['eta_s'] is None
    # a failed run (no time left to estimate) is strict JSON too
    from scan_ros.experiments.runner import Progress
    failed = Progress('free_bending', 3, 49, float('nan'), 'failed', message='x').as_dict()
    assert strict_json(json.dumps(failed))['eta_s'] is None
    assert strict_json(json.dumps(Progress('p', 1, 2, 12.34, 'running').as_dict()))['eta_s'] \
        == 12.3


def _call(probe, srv_type, name, request, timeout=10.0):
    client = probe.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=5)
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert future.done(), f'{name} did not answer'
    return future.result()


def _topics(run_dir):
    from mcap.reader import make_reader
    out = {}
    with open(run_dir / 'run.mcap', 'rb') as f:
        for _s, channel, _m, decoded in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            out.setdefault(channel.topic, []).append(decoded)
    return out


def test_run_records_every_step_and_leaves_the_rig_safe(rig, tmp_path):
    node, plant, probe, status = rig()
    result = _call(probe, Trigger, names.EXPERIMENT_START, Trigger.Request())
    assert result.success and result.message == str(tmp_path / 'run')
    assert not _call(probe, Trigger, names.EXPERIMENT_START, Trigger.Request()).success
    assert node.wait_done(60)
    run = tmp_path / 'run'
    info = read_run_info(run)
    assert info['state'] == 'finished' and info['steps_recorded'] == 5
    rows = read_steps(run)
    assert [r['label'] for r in rows] == ['c1_load_0.00N', 'c1_load_0.50N', 'c1_load_1.00N',
                                          'c1_unload_0.50N', 'c1_unload_0.00N']
    for r in rows:
        assert r['settled']
        assert r['tension_cable_a_n'] == pytest.approx(r['setpoint_cable_a_n'], abs=0.02)
        assert r['tip_x_m'] == pytest.approx(0.005 * r['tension_cable_a_n'], abs=1e-4)
        assert r['tip_error_m'] == pytest.approx(0.0003, abs=1e-4)
        # servo positions come from the raw-kept servo/joint_states at record time
        assert r['servo_servo_a_rad'] == pytest.approx(0.1 * r['tension_cable_a_n'], abs=0.01)
    assert (run / 'steps.csv').read_text().count('\n') == 6
    # safe stop: torque on at the start, then release and torque off, setpoints back to 0
    assert plant.torque_calls == [True, False] and plant.release_calls == 1
    assert plant.setpoints_seen[-1] == {'cable_a': 0.0, 'cable_b': 0.0}
    # status: step n of N with time left, ending 'finished'
    steps_seen = {s['step'] for s in status if s['state'] == 'running'}
    assert steps_seen == {1, 2, 3, 4, 5} and all(s['steps'] == 5 for s in status if s['steps'])
    assert status[-1]['state'] == 'finished'
    # the recording holds every topic of the run, including the node's own outputs
    topics = _topics(run)
    for topic in (names.TENSION, names.CAMERA_TIP, names.MODEL_TIP, names.TENSION_SETPOINT,
                  names.EXPERIMENT_STATUS, names.SIM_TIP_WRENCH):
        assert '/scan/' + topic in topics, topic
    setpoints = [tuple(m.effort) for m in topics['/scan/' + names.TENSION_SETPOINT]]
    assert (1.0, 0.0) in setpoints and setpoints[-1] == (0.0, 0.0)
    segs = sorted(p.name for p in (run / 'segments').glob('*.mcap'))
    assert segs[0] == '0000_prepare.mcap' and segs[-1].endswith('_safe_stop.mcap')
    assert len(segs) == 5 + 2


def test_a_run_whose_torque_is_refused_fails_at_once_and_stops_safely(rig, tmp_path):
    """servo_node refuses torque on: the run fails before the first step, with the reason,
    instead of timing out step after step on limp servos."""
    node, plant, probe, status = rig()
    plant.torque_refused = 'servo bus down'
    started = time.monotonic()
    assert _call(probe, Trigger, names.EXPERIMENT_START, Trigger.Request()).success
    assert node.wait_done(30)
    info = read_run_info(tmp_path / 'run')
    assert info['state'] == 'failed' and info['steps_recorded'] == 0
    assert info['error'] == 'servo_node did not switch torque on (torque on: servo bus down)'
    assert time.monotonic() - started < 10          # no step waited for its settle timeout
    assert plant.torque_calls == [True, False] and plant.release_calls == 1
    assert status[-1]['state'] == 'failed' and 'torque on' in status[-1]['message']


def test_abort_mid_run_stops_safely_and_keeps_the_recording(rig, tmp_path):
    node, plant, probe, status = rig(tension_max_n=4.0, cycles=3, min_dwell_s=0.4)
    assert _call(probe, Trigger, names.EXPERIMENT_START, Trigger.Request()).success
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not any(
            s['state'] == 'running' and s['step'] >= 3 for s in status):
        time.sleep(0.02)
    assert _call(probe, Trigger, names.EXPERIMENT_ABORT, Trigger.Request()).success
    assert node.wait_done(20)
    run = tmp_path / 'run'
    assert read_run_info(run)['state'] == 'aborted'
    rows = read_steps(run)
    assert 2 <= len(rows) < 49
    assert plant.torque_calls[-1] is False and plant.release_calls == 1
    assert plant.setpoints_seen[-1] == {'cable_a': 0.0, 'cable_b': 0.0}
    topics = _topics(run)
    assert len(topics['/scan/' + names.TENSION]) > 10
    assert not _call(probe, Trigger, names.EXPERIMENT_ABORT, Trigger.Request()).success


def test_bench_rig_prompts_the_operator_and_waits_for_confirm(rig, tmp_path):
    node, plant, probe, status = rig(
        rig='bench', protocol='stiffness', stiffness_tensions_n=[0.5], force_start_n=0.1,
        force_max_n=0.2, force_step_n=0.1)
    prompts = []
    probe.create_subscription(String, names.EXPERIMENT_PROMPT,
                              lambda m: prompts.append(m.data), 10)
    assert _call(probe, Trigger, names.EXPERIMENT_START, Trigger.Request()).success
    confirmed = 0
    deadline = time.monotonic() + 40
    while not node.wait_done(0.05) and time.monotonic() < deadline:
        if status and status[-1]['state'] == 'waiting_operator' and \
                len([p for p in prompts if p]) > confirmed:
            time.sleep(0.1)  # the operator takes a moment
            assert _call(probe, Trigger, names.EXPERIMENT_CONFIRM, Trigger.Request()).success
            confirmed += 1
    assert read_run_info(tmp_path / 'run')['state'] == 'finished'
    assert confirmed == 3
    real = [p for p in prompts if p and 'XYZ stage' in p]
    assert len(real) == 2 and '0.100 N' in real[0] and '0.200 N' in real[1]
    # on the bench nothing is sent to the simulated rig
    assert plant.force == 0.0
    assert not _call(probe, Trigger, names.EXPERIMENT_CONFIRM, Trigger.Request()).success

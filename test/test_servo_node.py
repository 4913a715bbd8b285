"""servo_node in-process: the real Dynamixel backend against the emulator, and an injected bus."""

from __future__ import annotations

import time

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from servo_testing import (
    SLOW_RAD_S,
    PlantBus,
    ProportionalController,
    patient_sdk,  # noqa: F401 - autouse fixture
)

from scan_ros import names
from scan_ros.config import ConfigError
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant
from scan_ros.nodes import diagnostics
from scan_ros.nodes.servo_node import ServoNode


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_publishes_joint_states_and_cable_displacement(rig_factory, protocol):
    plant = FiniteSpeedPlant(initial_rad={1: 0.2, 2: -0.1})
    rig = rig_factory(protocol=protocol, plant=plant, spool_radius_m=0.02)
    assert rig.spin_until(lambda: len(rig.joints) >= 20 and rig.cables)
    js, cable = rig.joints[-1], rig.cables[-1]
    assert list(js.name) == ['servo_a', 'servo_b']
    assert js.position[0] == pytest.approx(0.2, abs=0.002)
    assert js.position[1] == pytest.approx(-0.1, abs=0.002)
    assert list(cable.name) == list(names.CABLE_NAMES)
    assert cable.position[0] == pytest.approx(0.02 * 0.2, abs=5e-5)
    assert js.header.stamp.sec > 0


def test_commands_in_rad_and_in_metres(rig_factory):
    rig = rig_factory(protocol='2.0')
    rig.constant_tension(1.0)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    assert rig.emu.read(1, 'torque_enable') == 1
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.5])
    rig.publish(names.CABLE_COMMAND, ['cable_b'], [0.004])     # 4 mm on a 10 mm spool
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.5) < 0.003
                          and abs(rig.position(1) - 0.4) < 0.003)
    assert rig.spin_until(lambda: abs(rig.cables[-1].position[1] - 0.004) < 3e-5)
    rig.torque(False)
    assert rig.emu.read(1, 'torque_enable') == 0 and rig.emu.read(2, 'torque_enable') == 0


def test_commands_are_refused_with_torque_off(rig_factory):
    rig = rig_factory(require_tension=False)
    assert rig.spin_until(lambda: rig.joints)
    problems = rig.node.loop.command_positions({'servo_a': 0.5, 'nonsense': 1.0})
    assert any('torque is off' in p for p in problems)
    assert any('unknown name' in p for p in problems)
    rig.spin_for(0.2)
    assert rig.position(0) == pytest.approx(0.0, abs=0.002)


def test_tension_setpoint_is_tracked_by_the_controller(rig_factory):
    rig = rig_factory(controller_factory=ProportionalController)
    rig.spring_tension(n_per_rad=10.0)            # 2 N at 0.2 rad
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.TENSION_SETPOINT, ['cable_a'], [2.0])
    assert rig.spin_until(lambda: abs(10.0 * rig.position(0) - 2.0) < 0.05, timeout_s=8.0)
    channel = rig.node.loop.channels[0]
    assert channel.mode == 'tension' and channel.controller.resets >= 1
    assert 0.0 <= channel.controller.last_age_s < 1.0    # the sample's age is passed on
    problems = rig.node.loop.command_tensions({'cable_a': 12.0})
    assert problems and 'outside 0 .. 10 N' in problems[0]


def test_stop_holds_mid_motion_and_release_backs_off(rig_factory):
    rig = rig_factory(plant=FiniteSpeedPlant(speed_rad_s=SLOW_RAD_S))
    rig.constant_tension(1.0)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.SERVO_COMMAND, ['servo_a', 'servo_b'], [1.2, 0.6])
    assert rig.spin_until(lambda: rig.position(0) > 0.3)
    response = rig.call(names.SERVO_STOP)
    assert response.success
    rig.spin_for(0.3)
    held = rig.position(0)
    assert 0.3 < held < 0.8
    rig.spin_for(0.3)
    assert rig.position(0) == pytest.approx(held, abs=0.003)
    assert rig.call(names.SERVO_RELEASE).success
    assert rig.spin_until(lambda: abs(rig.position(0)) < 0.01 and abs(rig.position(1)) < 0.01)


def _param_value(**kw) -> ParameterValue:
    return ParameterValue(**kw)


def test_parameter_services_answer_mid_motion(rig_factory):
    rig = rig_factory(plant=FiniteSpeedPlant(speed_rad_s=SLOW_RAD_S))
    rig.constant_tension(1.0)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [1.4])
    assert rig.spin_until(lambda: rig.position(0) > 0.1)
    get = rig.probe.create_client(GetParameters, 'servo_node/get_parameters')
    put = rig.probe.create_client(SetParameters, 'servo_node/set_parameters')
    assert rig.spin_until(lambda: get.service_is_ready() and put.service_is_ready())
    t0 = time.monotonic()
    future = get.call_async(GetParameters.Request(names=['tension_limit_n', 'protocol']))
    assert rig.spin_until(future.done, 2.0)
    latency = time.monotonic() - t0
    assert [v.double_value for v in future.result().values][:1] == [10.0]
    assert latency < 0.5 and rig.node.loop.channels[0].state.moving
    changes = [ParameterMsg(name='tension_limit_n', value=_param_value(
                   type=ParameterType.PARAMETER_DOUBLE, double_value=8.0)),
               ParameterMsg(name='port', value=_param_value(
                   type=ParameterType.PARAMETER_STRING, string_value='/dev/ttyUSB7')),
               ParameterMsg(name='position_max_rad', value=_param_value(
                   type=ParameterType.PARAMETER_DOUBLE, double_value=-0.9))]
    future = put.call_async(SetParameters.Request(parameters=changes))
    assert rig.spin_until(future.done, 2.0)
    ok, read_only, crossed = future.result().results
    assert ok.successful and rig.node.config.tension_limit_n == 8.0
    assert not read_only.successful                     # port needs a restart
    assert not crossed.successful and 'position_min_rad' in crossed.reason
    assert rig.node.config.position_max_rad == 1.5


def test_diagnostics_report_each_servo_and_the_bus(rig_factory):
    rig = rig_factory(plant=FiniteSpeedPlant(temperature_c=41.0, voltage_v=11.8),
                      require_tension=False)
    st = rig.wait_status('servo_a (id 1)', diagnostics.OK)
    values = {kv.key: kv.value for kv in st.values}
    assert values['temperature_c'] == '41' and values['voltage_v'] == '11.8'
    assert values['hardware_errors'] == 'none' and 'load_fraction' in values
    assert st.hardware_id.endswith(':1') and rig.link in st.hardware_id
    bus = rig.wait_status('servo_node: bus', diagnostics.OK)
    values = {kv.key: kv.value for kv in bus.values}
    assert values['protocol'] == '1.0' and float(values['loop_hz']) > 20
    rig.plant.temperature_c = 70.0
    hot = rig.wait_status('servo_b (id 2)', diagnostics.WARN)
    assert 'hot: 70 degC' in hot.message


def test_injected_bus_with_backend_sim(rig_factory):
    bus = PlantBus(plant=FiniteSpeedPlant(initial_rad=0.3))
    rig = rig_factory(bus=bus, backend='sim', require_tension=False)
    assert rig.spin_until(lambda: len(rig.joints) > 5)
    assert rig.position(1) == pytest.approx(0.3)
    rig.torque(True)
    rig.publish(names.SERVO_COMMAND, ['servo_b'], [0.1])
    assert rig.spin_until(lambda: abs(rig.position(1) - 0.1) < 1e-6)
    assert bus.torque_calls == [True, True]       # one torque write per servo


def test_backend_sim_without_a_bus_and_bad_parameters_are_one_line_errors(ros_context):
    from rclpy.parameter import Parameter
    with pytest.raises(ConfigError, match="backend 'sim'") as exc:
        ServoNode(context=ros_context, parameter_overrides=[Parameter('backend', value='sim')])
    assert '\n' not in str(exc.value)
    with pytest.raises(ConfigError, match='cable_names: needs 2 entries'):
        ServoNode(context=ros_context, bus=PlantBus(), parameter_overrides=[
            Parameter('cable_names', value=['a', 'b', 'c'])])
    with pytest.raises(ConfigError, match='safe_position_rad'):
        ServoNode(context=ros_context, bus=PlantBus(), parameter_overrides=[
            Parameter('safe_position_rad', value=2.0)])


def test_tension_controller_parameters_are_declared(ros_context):
    """The controller's settings are ROS parameters (tension_control.*) with ranges."""
    from rclpy.parameter import Parameter

    from scan_ros.hardware.sim.backends import SimServoBus
    from scan_ros.hardware.sim.world import SimulatedRig
    from scan_ros.nodes.servo_node import ServoNode

    bus = SimServoBus(rig=SimulatedRig())
    node = ServoNode(bus=bus, context=ros_context, parameter_overrides=[
        Parameter('backend', value='sim'),
        Parameter('tension_control.max_speed_m_s', value=0.004)])
    try:
        assert node.get_parameter('tension_control.max_speed_m_s').value == 0.004
        desc = node.describe_parameter('tension_control.max_speed_m_s')
        assert desc.floating_point_range
        result = node.set_parameters([Parameter('tension_control.deadband_n', value=0.01)])[0]
        assert not result.successful and 'restart' in result.reason
    finally:
        node.shutdown()
        node.destroy_node()


def test_the_state_is_published_at_state_rate_hz_not_every_cycle(rig_factory):
    """At 200 bus cycles a second, servo/joint_states and cable/displacement come at
    state_rate_hz (here 10 Hz), while the bus cycles on."""
    from scan_ros.nodes.servo_node import ServoNodeConfig, state_due
    cfg = ServoNodeConfig(rate_hz=200.0, state_rate_hz=50.0)
    assert state_due(0.0, -1e9, cfg)
    assert not state_due(0.0175 - 1e-6, 0.0, cfg) and state_due(0.0175, 0.0, cfg)
    assert state_due(0.0, 0.0, ServoNodeConfig(rate_hz=20.0, state_rate_hz=50.0))
    rig = rig_factory(protocol='2.0', rate_hz=200.0, state_rate_hz=10.0)
    assert rig.spin_until(lambda: len(rig.joints) >= 2)
    cycles, joints, cables = rig.node.loop.cycles, len(rig.joints), len(rig.cables)
    started = time.monotonic()
    rig.spin_until(lambda: time.monotonic() - started > 2.0)
    span = time.monotonic() - started
    cycles, joints = rig.node.loop.cycles - cycles, len(rig.joints) - joints
    assert cycles > 3 * joints                    # not one message per cycle
    assert 0 < joints <= 10.0 * span + 2 and len(rig.cables) - cables <= 10.0 * span + 2

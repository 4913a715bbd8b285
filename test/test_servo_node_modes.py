"""servo_node refuses servos in which goal positions do nothing: at start and on reconnect."""

from __future__ import annotations

import pytest
from servo_testing import patient_sdk  # noqa: F401 - autouse fixture
from std_srvs.srv import SetBool

from scan_ros import names
from scan_ros.nodes import diagnostics


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


@pytest.mark.parametrize('protocol,mode,says', [
    ('1.0', 'wheel', 'servo 2: CW/CCW Angle Limit (addr 6/8) are 0/0 = wheel mode'),
    ('2.0', 'velocity', 'servo 2: Operating Mode (addr 11) is 1 = velocity mode')])
def test_start_is_refused_with_an_error_status_and_torque_stays_off(rig_factory, protocol,
                                                                    mode, says):
    rig = rig_factory(protocol=protocol, torque_on_start=True,
                      prepare=lambda emu: emu.set_mode(2, mode))
    bus = rig.wait_status('servo_node: bus', diagnostics.ERROR)
    assert says in bus.message and 'Dynamixel Wizard' in bus.message
    assert says in values(bus)['last_error']
    servo = rig.wait_status('servo_b (id 2)', diagnostics.ERROR)
    assert says in servo.message
    response = rig.call(names.SERVO_TORQUE, SetBool.Request(data=True))
    assert not response.success and says in response.message
    rig.spin_for(0.3)
    assert not rig.joints                                  # never connected
    assert rig.emu.read(1, 'torque_enable') == 0 and rig.emu.read(2, 'torque_enable') == 0
    assert rig.emu.counters['write_instructions'] == 0     # no EEPROM write, no torque
    assert rig.node.loop.connect_attempts >= 1


def test_a_servo_switched_to_wheel_mode_is_refused_on_reconnect(rig_factory):
    rig = rig_factory(protocol='1.0', require_tension=False, reconnect_max_s=0.2)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    assert rig.emu.read(1, 'torque_enable') == 1
    rig.emu.unplug()
    rig.emu.set_mode(1, 'wheel')          # someone changed it while the cable was out
    rig.emu.replug()
    bus = rig.wait_status('servo_node: bus', diagnostics.ERROR, timeout_s=10.0)
    rig.spin_until(lambda: 'wheel mode' in (rig.status('servo_node: bus').message or ''),
                   timeout_s=10.0)
    assert 'servo 1: CW/CCW Angle Limit (addr 6/8) are 0/0 = wheel mode' in \
        rig.status('servo_node: bus').message, bus.message
    # the servo kept its torque through the unplug; the refusal switched it off
    assert rig.emu.read(1, 'torque_enable') == 0
    assert rig.node.loop.connected is False

"""Every safety rule of servo_node, against the emulator through the real Dynamixel backend."""

from __future__ import annotations

import math
import threading
import time

import pytest
from rclpy.context import Context
from servo_testing import (
    SLOW_RAD_S,
    patient_sdk,  # noqa: F401 - autouse fixture
)
from std_srvs.srv import SetBool

from scan_ros import names
from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel.bus import DynamixelBus
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant
from scan_ros.nodes import diagnostics
from scan_ros.nodes.servo_node import run


def test_goals_are_clamped_to_the_software_limits(rig_factory):
    rig = rig_factory(position_min_rad=-0.4, position_max_rad=0.9)
    rig.constant_tension(1.0)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    problems = rig.node.loop.command_positions({'servo_a': 3.0, 'servo_b': -2.0})
    assert any('clamped to the limit 0.9 rad' in p for p in problems)
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.9) < 0.003
                          and abs(rig.position(1) + 0.4) < 0.003)
    rig.spin_for(0.2)
    assert rig.emu.read(1, 'goal_position') == 2048 + round(0.9 / ct.RAD_PER_COUNT)
    assert rig.node.loop.channels[0].clamped == 1


def test_tension_ceiling_backs_off_to_the_safe_position(rig_factory):
    rig = rig_factory(plant=FiniteSpeedPlant(speed_rad_s=SLOW_RAD_S))
    rig.spring_tension(n_per_rad=20.0)                 # the 10 N limit is at 0.5 rad
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [1.0])
    error = rig.wait_status('servo_a', diagnostics.ERROR)
    assert 'tension over the 10 N limit' in error.message
    refused = rig.node.loop.command_positions({'servo_a': 0.8})
    assert refused and 'over the tension limit' in refused[0]
    assert rig.spin_until(lambda: abs(rig.position(0)) < 0.005)
    peak = max(js.position[0] for js in rig.joints)
    assert 0.5 <= peak < 0.6                            # stopped within a few cycles
    assert rig.spin_until(lambda: not rig.node.loop.channels[0].tripped)
    assert rig.node.loop.command_positions({'servo_a': 0.3}) == []   # 6 N: allowed again
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.3) < 0.003)


def _pulled(rig_factory, rad: float, tension_n: float, **params):
    """A rig with servo_a pulled to ``rad`` under ``tension_n`` on a slow plant."""
    rig = rig_factory(plant=FiniteSpeedPlant(speed_rad_s=SLOW_RAD_S), **params)
    rig.constant_tension(tension_n)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [rad])
    assert rig.spin_until(lambda: abs(rig.position(0) - rad) < 0.003)
    return rig


def test_stale_tension_holds_a_loaded_cable_but_allows_release(rig_factory):
    rig = _pulled(rig_factory, 0.3, 2.0, tension_timeout_s=0.2)
    rig.tension = None                                  # the load cell goes quiet
    error = rig.wait_status('servo_a', diagnostics.ERROR)
    assert 'no fresh tension on a loaded cable: holding' in error.message
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.8])
    rig.spin_for(0.5)
    assert rig.position(0) == pytest.approx(0.3, abs=0.003)          # never pulled
    assert rig.emu.read(1, 'goal_position') == 2048 + round(0.3 / ct.RAD_PER_COUNT)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.1])           # releasing is safe
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.1) < 0.003)
    rig.constant_tension(1.0)                                        # tension is back
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.4])
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.4) < 0.003)


def test_stale_tension_a_release_lowers_the_hold_for_good(rig_factory):
    """Blind: no goal beyond the least-pulled position reached since the tension went stale."""
    rig = _pulled(rig_factory, 0.3, 2.0, tension_timeout_s=0.2)
    rig.tension = None                                  # the load cell goes quiet
    rig.wait_status('servo_a', diagnostics.ERROR)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.0])           # release: obeyed
    assert rig.spin_until(lambda: abs(rig.position(0)) < 0.003)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.6])           # pull again: blind
    rig.spin_for(0.6)
    assert max(js.position[0] for js in rig.joints[-20:]) < 0.003
    assert rig.emu.read(1, 'goal_position') == 2048                 # 0 rad
    # a second release half-way: the hold follows it down, never back up
    rig.constant_tension(2.0)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.5])
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.5) < 0.003)
    rig.tension = None
    rig.wait_status('servo_a', diagnostics.ERROR)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.0])
    assert rig.spin_until(lambda: rig.position(0) < 0.35)
    mark = len(rig.joints)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.45])          # while still releasing
    assert rig.spin_until(lambda: rig.position(0) < 0.003)
    rig.spin_for(0.3)                                                # and it stays there
    after = [js.position[0] for js in rig.joints[mark:]]
    assert after and all(b <= a + 0.002 for a, b in zip(after, after[1:], strict=False))
    assert rig.position(0) < 0.003
    rig.constant_tension(1.0)                                        # tension is back
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.4])
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.4) < 0.003)


@pytest.mark.parametrize('reading', [math.inf, -math.inf, math.nan])
def test_a_display_overload_backs_off_like_the_ceiling(rig_factory, reading):
    """tension_node publishes +inf for an OL frame (-inf negative): over the ceiling."""
    rig = _pulled(rig_factory, 1.0, 3.0)
    rig.tension = lambda: {'cable_a': reading, 'cable_b': 3.0}
    error = rig.wait_status('servo_a', diagnostics.ERROR)
    assert 'tension over the 10 N limit' in error.message
    assert rig.spin_until(lambda: abs(rig.position(0)) < 0.005)      # backed off
    refused = rig.node.loop.command_positions({'servo_a': 0.8})
    assert refused and 'over the tension limit' in refused[0]
    rig.constant_tension(1.0)                                        # a finite reading again
    assert rig.spin_until(lambda: not rig.node.loop.channels[0].tripped)
    assert rig.node.loop.command_positions({'servo_a': 0.3}) == []


def test_a_cable_whose_tension_was_never_measured_is_not_pulled(rig_factory):
    rig = rig_factory()
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.CABLE_COMMAND, ['cable_b'], [0.005])
    warn = rig.wait_status('servo_b', diagnostics.WARN)
    assert 'pulling blocked' in warn.message
    rig.spin_for(0.3)
    assert rig.position(1) == pytest.approx(0.0, abs=0.002)


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_overload_is_an_error_and_commands_wait_for_clear_error(rig_factory, protocol):
    rig = rig_factory(protocol=protocol)
    rig.constant_tension(1.0)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.emu.inject(1, 'overload')
    error = rig.wait_status('servo_a', diagnostics.ERROR)
    assert 'fault: overload' in error.message
    assert {kv.key: kv.value for kv in error.values}['hardware_errors'] == 'overload'
    refused = rig.node.loop.command_positions({'servo_a': 0.5})
    assert refused and 'servo fault (overload)' in refused[0]
    response = rig.call(names.SERVO_TORQUE, SetBool.Request(data=True))
    assert not response.success and 'clear_error' in response.message
    response = rig.call(names.SERVO_CLEAR_ERROR)                     # cause still there
    assert not response.success and 'still faulted' in response.message
    rig.emu.inject(1, 'overload', active=False)
    response = rig.call(names.SERVO_CLEAR_ERROR)
    assert response.success, response.message
    rig.wait_status('servo_a', diagnostics.OK)
    rig.torque(True)                                   # P2's reboot turned torque off
    assert rig.node.loop.command_positions({'servo_a': 0.5}) == []
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.5) < 0.003)


def test_unplug_keeps_running_reconnects_and_does_not_resume_old_goals(rig_factory):
    rig = rig_factory(plant=FiniteSpeedPlant(speed_rad_s=SLOW_RAD_S),
                      reconnect_min_s=0.05, reconnect_max_s=0.4)
    rig.constant_tension(1.0)
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [1.2])
    assert rig.spin_until(lambda: rig.position(0) > 0.2)
    opens = []
    real_open = rig.node.bus.open

    def recording_open():
        opens.append(time.monotonic())
        real_open()
    rig.node.bus.open = recording_open
    rig.emu.unplug()
    error = rig.wait_status('servo_node: bus', diagnostics.ERROR)
    assert 'disconnected' in error.message
    loop = rig.node.loop
    assert 'bus disconnected' in loop.command_positions({'servo_a': 0.0})[0]
    # the adapter lost power with the servos: they stopped where they were
    rig.emu.write(1, 'goal_position', rig.emu.read(1, 'present_position'))
    held = rig.emu.position_rad(1)
    count = len(rig.joints)
    rig.spin_for(1.2)
    assert len(rig.joints) <= count + 1                 # nothing published while lost
    gaps = [b - a for a, b in zip(opens, opens[1:], strict=False)]
    assert len(opens) >= 4 and gaps[0] < 0.2            # retries at once, then backs off
    assert all(0.04 < g < 0.4 + 0.2 for g in gaps) and max(gaps) > 0.3
    assert rig.node._thread.is_alive()
    rig.emu.replug()
    assert rig.spin_until(lambda: loop.connected and len(rig.joints) > count + 5)
    assert loop.reconnects == 1
    rig.spin_for(0.4)
    assert rig.position(0) == pytest.approx(held, abs=0.003)        # the old 1.2 is gone
    assert rig.node.loop.command_positions({'servo_a': 0.1}) == []
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.1) < 0.003)


# -- torque off on exit ----------------------------------------------------------------------

def _run_in_main_thread(args, stop_when, bus=None):
    """run() the node here; another thread calls ``stop_when(context)``. Returns the code."""
    context = Context()
    helper = threading.Thread(target=stop_when, args=(context,), daemon=True)
    helper.start()
    code = run(args, bus=bus, context=context)
    helper.join(timeout=5.0)
    return code


def _wait(predicate, timeout_s=8.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_torque_off_after_a_shutdown_request(tmp_path):
    link = str(tmp_path / 'usb-dxl')
    with DynamixelEmulator('1.0', (1, 2), link_path=link, return_delay_s=0.0) as emu:
        seen = {}

        def stop(context):
            seen['on'] = _wait(lambda: emu.read(1, 'torque_enable') == 1
                               and emu.read(2, 'torque_enable') == 1)
            context.try_shutdown()          # what a launch file's shutdown does
        code = _run_in_main_thread(['servo_node', '--ros-args', '-p', f'port:={link}',
                                    '-p', 'torque_on_start:=true'], stop)
        assert seen['on'] and code == 0
        assert emu.read(1, 'torque_enable') == 0 and emu.read(2, 'torque_enable') == 0


class _CrashingBus(DynamixelBus):
    """The real bus with a bug that strikes after some cycles."""

    def __init__(self, config, crash_after: int) -> None:
        super().__init__(config)
        self.crash_after, self.reads = crash_after, 0

    def read_states(self):
        self.reads += 1
        if self.reads > self.crash_after:
            raise ZeroDivisionError('bug in the cycle')
        return super().read_states()


def test_torque_off_when_the_bus_thread_crashes(tmp_path, capsys):
    with DynamixelEmulator('2.0', (1, 2), return_delay_s=0.0) as emu:
        bus = _CrashingBus(DynamixelConfig(port=emu.path, protocol=2.0), crash_after=60)
        seen = {}

        def watch(context):
            seen['on'] = _wait(lambda: emu.read(1, 'torque_enable') == 1)
            seen['stopped'] = _wait(lambda: not context.ok())
        code = _run_in_main_thread(['servo_node', '--ros-args', '-p', 'protocol:=2.0',
                                    '-p', 'torque_on_start:=true'], watch, bus=bus)
        assert seen['on'] and seen['stopped'] and code == 1
        assert emu.read(1, 'torque_enable') == 0 and emu.read(2, 'torque_enable') == 0
    err = capsys.readouterr().err
    assert 'servo loop crashed: ZeroDivisionError: bug in the cycle' in err
    assert 'Traceback' not in err


def test_a_second_safe_stop_after_a_crash_reports_nothing():
    """The bus thread's crash path turns torque off; the node's shutdown then calls
    safe_stop again: no second, false 'torque off failed/not possible' line."""
    from servo_testing import PlantBus

    from scan_ros.control.servo_loop import ServoLoop, ServoNodeConfig
    bus = PlantBus()
    cfg = ServoNodeConfig(backend='sim', require_tension=False, torque_on_start=True)
    loop = ServoLoop(bus, cfg, ['servo_a', 'servo_b'], ['cable_a', 'cable_b'])
    assert loop.connect() and bus.torque == {1: True, 2: True}
    assert loop.safe_stop() is None and bus.torque == {1: False, 2: False}
    assert loop.safe_stop() is None


def test_safe_stop_retries_a_lost_reply_and_switches_every_servo_off():
    """A status packet lost at the safe stop (a busy PC, a noisy bus) must not leave a servo
    pulling, nor keep the next servo from being switched off."""
    from servo_testing import PlantBus

    from scan_ros.control.servo_loop import TORQUE_ATTEMPTS, ServoLoop, ServoNodeConfig
    from scan_ros.hardware.interfaces import DeviceError

    class LossyBus(PlantBus):
        def __init__(self, failures: dict[int, int]) -> None:
            super().__init__()
            self.failures = failures            # servo id -> replies lost before one arrives

        def set_torque(self, enabled, servo_ids=None):
            for sid in servo_ids if servo_ids is not None else self.servo_ids:
                if not enabled and self.failures.get(sid, 0) > 0:
                    self.failures[sid] -= 1
                    raise DeviceError(f'servo {sid} write torque_enable: no status packet')
                super().set_torque(enabled, [sid])

    cfg = ServoNodeConfig(backend='sim', require_tension=False, torque_on_start=True)
    bus = LossyBus({1: TORQUE_ATTEMPTS - 1})
    loop = ServoLoop(bus, cfg, ['servo_a', 'servo_b'], ['cable_a', 'cable_b'])
    assert loop.connect() and bus.torque == {1: True, 2: True}
    assert loop.safe_stop() is None and bus.torque == {1: False, 2: False}

    bus = LossyBus({1: 10 * TORQUE_ATTEMPTS})      # servo 1 never answers
    loop = ServoLoop(bus, cfg, ['servo_a', 'servo_b'], ['cable_a', 'cable_b'])
    assert loop.connect()
    problem = loop.safe_stop()
    assert problem == 'torque off failed: servo 1 write torque_enable: no status packet'
    assert bus.torque[2] is False


def test_the_bus_report_gives_the_tension_readings_age_on_arrival_and_in_use():
    """How old the readings are when they arrive and when the tension controller uses them
    (the overshoot bound allows the less lead the older they are): in the bus diagnostics."""
    from servo_testing import PlantBus, ProportionalController

    from scan_ros.control.servo_loop import ServoLoop, ServoNodeConfig
    now = [100.0]
    cfg = ServoNodeConfig(backend='sim', torque_on_start=True)
    loop = ServoLoop(PlantBus(), cfg, ['servo_a', 'servo_b'], ['cable_a', 'cable_b'],
                     ProportionalController, clock=lambda: now[0])
    assert loop.connect()
    assert not loop.command_tensions({'cable_a': 1.0})
    loop.tension_measured({'cable_a': 0.5, 'cable_b': 0.0}, age_s=0.030)
    for _ in range(3):                  # three cycles 5 ms apart on the same reading
        now[0] += 0.005
        loop.cycle()
    _, _, values = loop.bus_report()
    assert values['tension_age_arrival_p50_ms'] == '30.0'
    assert values['tension_age_use_p50_ms'] == '40.0'      # 30 ms + 5, 10, 15 ms held
    assert values['tension_age_use_max_ms'] == '45.0'


def test_the_torque_service_retries_a_lost_reply_and_is_never_left_half_on():
    """servo/enable_torque: a status packet lost once (a busy PC, a noisy bus) is retried,
    not a failed run; a servo that never answers leaves every servo off, not one on."""
    from servo_testing import PlantBus

    from scan_ros.control.servo_loop import TORQUE_ATTEMPTS, ServoLoop, ServoNodeConfig
    from scan_ros.hardware.interfaces import DeviceError

    class LossyBus(PlantBus):
        def __init__(self, failures: dict[tuple[int, bool], int]) -> None:
            super().__init__()
            self.failures = failures        # (servo id, enabled) -> replies lost

        def set_torque(self, enabled, servo_ids=None):
            for sid in servo_ids if servo_ids is not None else self.servo_ids:
                if self.failures.get((sid, enabled), 0) > 0:
                    self.failures[(sid, enabled)] -= 1
                    super().set_torque(enabled, [sid])      # the write lands, its reply not
                    raise DeviceError(f'servo {sid} write torque_enable: no status packet')
                super().set_torque(enabled, [sid])

    cfg = ServoNodeConfig(backend='sim', require_tension=False, torque_on_start=False)

    def run(bus, *switches):
        loop = ServoLoop(bus, cfg, ['servo_a', 'servo_b'], ['cable_a', 'cable_b'])
        assert loop.connect()
        loop.running = True
        results = []

        def ask():
            results.extend(loop.request('enable_torque', enable) for enable in switches)
        thread = threading.Thread(target=ask)
        thread.start()
        while thread.is_alive():
            loop.cycle()
        return results[-1]

    bus = LossyBus({(1, True): TORQUE_ATTEMPTS - 1})
    assert run(bus, True) == (True, 'torque on, holding the present positions')
    assert bus.torque == {1: True, 2: True}

    bus = LossyBus({(2, True): 10 * TORQUE_ATTEMPTS})       # servo 2 never answers
    ok, message = run(bus, True)
    assert not ok and 'servo 2 write torque_enable' in message and 'torque off again' in message
    assert bus.torque == {1: False, 2: False}

    bus = LossyBus({(1, False): TORQUE_ATTEMPTS - 1})
    assert run(bus, True, False) == (True, 'torque off')
    assert bus.torque == {1: False, 2: False}

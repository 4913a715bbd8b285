"""What the servos enforce by themselves: the Protocol 2.0 bus watchdog and the speed limit.

The emulator's side is driven with the stock dynamixel_sdk (what a real servo would see);
the bus, servo_node in-process and servo_node as a process killed with SIGKILL.
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import pytest
import rclpy
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, port_handler
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from servo_testing import patient_sdk, start_servo_node  # noqa: F401 - autouse fixture

from scan_ros import names
from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel.bus import DynamixelBus, WaitingPortHandler
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant
from scan_ros.hardware.sim.backends import SimServoBus
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig

ROOT = Path(__file__).resolve().parent.parent
P2 = ct.PROTOCOL2


@pytest.fixture(autouse=True)
def more_patient_sdk(patient_sdk, monkeypatch):  # noqa: F811 - builds on servo_testing's
    """These tests sleep through silences and then talk at once: on a loaded machine the
    emulator's thread (in this process) may answer late; give it 0.3 s, not 0.1 s."""
    monkeypatch.setattr(port_handler, 'LATENCY_TIMER', 150)


def _wait(predicate, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def _feed_until(bus: DynamixelBus, goals: dict[int, float], predicate,
                timeout_s: float = 10.0) -> bool:
    """Cycle the bus as servo_node does (read, then the goals again) until predicate(): if
    this thread stalls past the watchdog, the next cycle re-arms it and sends the goals."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        bus.read_states()
        bus.write_goal_positions(goals)
        if predicate():
            return True
        time.sleep(0.01)
    return False


def _goal_count(rad: float) -> int:
    return round((rad + math.pi) / ct.RAD_PER_COUNT)


# -- the emulated servo ---------------------------------------------------------------------

def test_emulated_watchdog_stops_a_silent_servo_and_locks_its_goal_until_cleared():
    plant = FiniteSpeedPlant(speed_rad_s=0.5)
    with DynamixelEmulator('2.0', (1,), plant=plant, return_delay_s=0.0) as emu:
        port = WaitingPortHandler(emu.path)
        assert port.openPort()
        sdk = PacketHandler(2.0)

        def write(reg: str, value: int):
            r = P2[reg]
            data = list(r.to_raw(value).to_bytes(r.size, 'little'))
            return sdk.writeTxRx(port, 1, r.address, r.size, data)

        def read(reg: str) -> int:
            r = P2[reg]
            data, result, _ = sdk.readTxRx(port, 1, r.address, r.size)
            assert result == COMM_SUCCESS
            return r.to_count(int.from_bytes(bytes(data), 'little'))

        try:
            assert write('bus_watchdog', 5) == (COMM_SUCCESS, 0)        # 5 x 20 ms
            assert write('torque_enable', 1) == (COMM_SUCCESS, 0)
            assert write('goal_position', _goal_count(1.0)) == (COMM_SUCCESS, 0)
            silent_from = time.monotonic()
            time.sleep(0.6)                                # silence: no packet at all
            stopped = emu.position_rad(1)
            # it stopped 0.1 s after the last packet (0.5 rad/s: about 0.05 rad), not at 1.0
            assert 0.0 < stopped <= 0.5 * (0.1 + 0.05) and stopped < 0.5 * 0.6
            assert time.monotonic() - silent_from >= 0.6
            assert read('bus_watchdog') == -1
            assert read('torque_enable') == 1                          # it holds, torque on
            assert emu.read(1, 'goal_position') == emu.read(1, 'present_position')
            _, error = write('goal_position', _goal_count(1.0))
            assert error == ct.P2_DATA_RANGE                           # goals are locked
            time.sleep(0.2)
            assert emu.position_rad(1) == pytest.approx(stopped, abs=ct.RAD_PER_COUNT)
            assert write('bus_watchdog', 0) == (COMM_SUCCESS, 0)       # cleared
            assert write('goal_position', _goal_count(0.2)) == (COMM_SUCCESS, 0)
            assert _wait(lambda: abs(emu.position_rad(1) - 0.2) < 0.003, 5.0)
        finally:
            port.closePort()


def test_emulated_watchdog_is_quiet_while_packets_keep_coming_and_with_torque_off():
    with DynamixelEmulator('2.0', (1, 2), return_delay_s=0.0) as emu:
        # 1 s, not 0.1 s: this test's own thread must not stall past it on a busy machine
        bus = DynamixelBus(DynamixelConfig(port=emu.path, protocol=2.0, bus_watchdog_s=1.0))
        bus.open()
        try:
            assert emu.read(1, 'bus_watchdog') == 50 and emu.read(2, 'bus_watchdog') == 50
            time.sleep(1.3)                                # silent, but torque is off
            assert emu.read(1, 'bus_watchdog') == 50
            bus.set_torque(True)
            end = time.monotonic() + 1.5
            while time.monotonic() < end:                  # a 100 Hz loop
                bus.read_states()
                time.sleep(0.01)
            assert emu.read(1, 'bus_watchdog') == 50 and emu.counters['watchdog_fired'] == 0
        finally:
            bus.set_torque(False)
            bus.close()


def test_protocol1_emulator_has_no_watchdog_register():
    assert 'bus_watchdog' not in ct.PROTOCOL1


# -- the bus ------------------------------------------------------------------------------

def test_bus_re_arms_a_fired_watchdog_holding_where_the_servo_stopped():
    plant = FiniteSpeedPlant(speed_rad_s=0.5)
    with DynamixelEmulator('2.0', (1, 2), plant=plant, return_delay_s=0.0) as emu:
        bus = DynamixelBus(DynamixelConfig(port=emu.path, protocol=2.0, bus_watchdog_s=0.1))
        bus.open()
        try:
            assert bus.watchdog_description == '0.10 s'
            bus.set_torque(True)
            bus.write_goal_positions({1: 1.0, 2: 1.0})
            time.sleep(0.5)                                 # the process stalled
            stopped = emu.position_rad(1)
            assert emu.read(1, 'bus_watchdog') == emu.read(2, 'bus_watchdog') == -1
            assert stopped < 0.2
            states = bus.read_states()                      # the next cycle
            assert states[1].watchdog_tripped and states[2].watchdog_tripped
            assert bus.watchdog_trips == 2
            assert emu.read(1, 'bus_watchdog') == 5                    # armed again
            assert states[1].position_rad == pytest.approx(stopped, abs=0.003)
            time.sleep(0.05)
            assert emu.position_rad(1) == pytest.approx(stopped, abs=0.003)  # no old goal
            assert _feed_until(bus, {1: 0.3, 2: 0.3},                  # goals work again
                               lambda: abs(emu.position_rad(1) - 0.3) < 0.003)
            assert not bus.read_states()[1].watchdog_tripped
        finally:
            bus.set_torque(False)
            bus.close()


def test_bus_clears_a_watchdog_that_fired_before_it_opened():
    with DynamixelEmulator('2.0', (1,), return_delay_s=0.0) as emu:
        emu.write(1, 'bus_watchdog', -1)                    # the last controller was killed
        emu.write(1, 'torque_enable', 1)
        bus = DynamixelBus(DynamixelConfig(port=emu.path, protocol=2.0, servo_ids=[1],
                                           servo_names=['a'], zero_offsets_rad=[math.pi],
                                           directions=[1], bus_watchdog_s=0.2))
        bus.open()               # mapping the indirect data needed torque off
        try:
            assert emu.read(1, 'bus_watchdog') == 10
            bus.set_torque(True)
            assert _feed_until(bus, {1: 0.1}, lambda: abs(emu.position_rad(1) - 0.1) < 0.003)
        finally:
            bus.set_torque(False)
            bus.close()


@pytest.mark.parametrize('protocol, register, count', [
    ('1.0', 'moving_speed', round(0.5 / (0.114 * ct.RPM))),
    ('2.0', 'profile_velocity', round(0.5 / (0.229 * ct.RPM)))])
def test_speed_limit_is_written_to_the_servos_and_holds(protocol, register, count):
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        # the watchdog off: this test reads the emulator, not the bus, while the servo moves
        bus = DynamixelBus(DynamixelConfig(port=emu.path, protocol=float(protocol),
                                           bus_watchdog_s=0.0))
        bus.set_speed_limit(0.5)
        bus.open()
        try:
            assert emu.read(1, register) == count and emu.read(2, register) == count
            bus.set_torque(True)
            start = emu.position_rad(1)
            t0 = time.monotonic()
            bus.write_goal_positions({1: 1.2, 2: 1.2})
            samples = []
            while time.monotonic() - t0 < 0.8:
                samples.append((time.monotonic() - t0, emu.position_rad(1) - start))
                time.sleep(0.02)
            # never faster than the limit (the plant alone would do 5.8 rad/s)
            assert all(moved <= 0.5 * t + 0.01 for t, moved in samples)
            assert samples[-1][1] > 0.1
            bus.set_speed_limit(0.0)                         # 0: the servo's own maximum
            assert emu.read(1, register) == 0
        finally:
            bus.set_torque(False)
            bus.close()


def test_simulated_servos_keep_the_speed_limit():
    clock = ManualClock()
    rig = SimulatedRig(SimRigConfig(cable_slack_m=[0.02, 0.02]), clock=clock)
    bus = SimServoBus(rig=rig)
    bus.open()
    bus.set_speed_limit(0.5)
    bus.set_torque(True)
    bus.write_goal_positions({1: 1.0, 2: 1.0})
    clock.advance(0.4)
    states = bus.read_states()
    assert states[1].position_rad == pytest.approx(0.2, abs=1e-6)
    bus.set_speed_limit(0.0)
    clock.advance(0.4)
    assert bus.read_states()[1].position_rad > 0.9


# -- servo_node ---------------------------------------------------------------------------

def test_servo_node_rides_out_a_stall_longer_than_the_watchdog(rig_factory):
    rig = rig_factory(protocol='2.0', bus_watchdog_s=0.1, require_tension=False,
                      late_cycle_factor=20.0)      # late: 0.2 s at 100 Hz
    assert rig.spin_until(lambda: rig.joints)
    rig.torque(True)
    loop = rig.node.loop
    real_read = rig.node.bus.read_states
    stalls = []

    def stalling_read():
        if not stalls:
            stalls.append(time.monotonic())
            time.sleep(0.4)                              # the PC is stuck for 0.4 s
        return real_read()
    rig.node.bus.read_states = stalling_read
    assert rig.spin_until(lambda: loop.watchdog_trips >= 1, 10.0)

    def reported():
        status = rig.status('servo_node: bus')
        values.update({kv.key: kv.value for kv in status.values} if status else {})
        return int(values.get('watchdog_trips', 0)) >= 1 and \
            int(values.get('late_cycles', 0)) >= 1       # counted when the next cycle starts
    values: dict[str, str] = {}
    assert rig.spin_until(reported, 5.0)
    assert values['bus_watchdog'] == '0.10 s'
    assert int(values['late_cycles']) >= 1 and float(values['cycle_max_total_ms']) >= 400
    rig.publish(names.SERVO_COMMAND, ['servo_a'], [0.4])          # still in control
    assert rig.spin_until(lambda: abs(rig.position(0) - 0.4) < 0.003, 10.0)


def test_a_killed_servo_node_leaves_p2_servos_stopped_by_their_watchdog(ros_context, spin,
                                                                        tmp_path):
    link = str(tmp_path / 'usb-FTDI_U2D2')
    plant = FiniteSpeedPlant(speed_rad_s=0.4)
    with DynamixelEmulator('2.0', (1, 2), plant=plant, link_path=link,
                           return_delay_s=0.0) as emu:
        proc = start_servo_node({'port': link, 'protocol': 2.0, 'torque_on_start': True,
                            'require_tension': False, 'rate_hz': 100.0,
                            'bus_watchdog_s': 0.1}, tmp_path)
        try:
            probe = rclpy.create_node('kill_probe', namespace=names.DEFAULT_NAMESPACE,
                                      context=ros_context)
            got: list[JointState] = []
            probe.create_subscription(JointState, names.SERVO_STATE, got.append,
                                      qos_profile_sensor_data)
            command = probe.create_publisher(JointState, names.SERVO_COMMAND, 10)
            executor = SingleThreadedExecutor(context=ros_context)
            executor.add_node(probe)
            assert spin(executor, lambda: got and emu.read(1, 'torque_enable') == 1, 30.0), \
                proc.stderr.read() if proc.poll() is not None else 'no joint states'

            def moving():
                command.publish(JointState(name=['servo_a', 'servo_b'], position=[1.2, 1.2]))
                return emu.position_rad(1) > 0.1
            assert spin(executor, moving, 20.0)
            os.kill(proc.pid, signal.SIGKILL)
            killed_at = emu.position_rad(1)
            proc.wait(timeout=10)
            time.sleep(1.0)
            stopped = emu.position_rad(1)
            time.sleep(0.3)
            assert emu.position_rad(1) == pytest.approx(stopped, abs=ct.RAD_PER_COUNT)
            # 0.4 rad/s for the 0.1 s watchdog (+ the time the kill took): far from 1.2
            assert stopped - killed_at < 0.4 * 0.5 and stopped < 1.0
            assert emu.read(1, 'bus_watchdog') == -1 and emu.read(2, 'bus_watchdog') == -1
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()

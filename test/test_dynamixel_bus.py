"""DynamixelBus (the real dynamixel_sdk backend) against the emulator, P1.0 and P2.0."""

from __future__ import annotations

import math
import os
import random
import time

import pytest
from servo_testing import (
    PATIENT_LATENCY_MS,
    patient_sdk,  # noqa: F401 - autouse fixture
)

from scan_ros.config import ConfigError
from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import packets as pk
from scan_ros.hardware.dynamixel.bus import DynamixelBus, ftdi_latency_warning
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant
from scan_ros.hardware.interfaces import CommunicationError, DeviceError, PortLostError

PROTOCOLS = ['1.0', '2.0']


def one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert '\n' not in text and text
    return text


def make(emu: DynamixelEmulator, **kwargs) -> DynamixelBus:
    kwargs.setdefault('protocol', float(emu.protocol))
    return DynamixelBus(DynamixelConfig(port=emu.path, **kwargs))


@pytest.mark.parametrize('protocol', PROTOCOLS)
def test_states_in_si_with_zero_offsets_and_directions(protocol):
    plant = FiniteSpeedPlant(initial_rad={1: 0.4, 2: 0.6}, load_per_rad=0.5,
                             temperature_c=47.0, voltage_v=11.6)
    with DynamixelEmulator(protocol, (1, 2), plant=plant, return_delay_s=0.0) as emu:
        bus = make(emu, zero_offsets_rad=[math.pi, math.pi + 0.1], directions=[1, -1])
        bus.open()
        try:
            states = bus.read_states()
            quantum = ct.RAD_PER_COUNT
            assert states[1].position_rad == pytest.approx(0.4, abs=quantum)
            assert states[2].position_rad == pytest.approx(-(0.6 - 0.1), abs=quantum)
            assert states[1].voltage_v == pytest.approx(11.6)
            assert states[1].temperature_c == 47.0
            assert not states[1].torque_enabled and states[1].errors == []
            bus.write_goal_positions({1: 0.4, 2: 0.3})       # servo 2: raw plant goal -0.2
            bus.set_torque(True)
            time.sleep(0.05)
            states = bus.read_states()
            assert states[1].torque_enabled and states[2].torque_enabled
            assert states[2].moving and states[2].velocity_rad_s > 0   # its +direction
            assert states[1].load_fraction == pytest.approx(0.2, abs=0.002)
            time.sleep(0.3)
            states = bus.read_states()
            assert states[2].position_rad == pytest.approx(0.3, abs=quantum)
            assert emu.position_rad(2) == pytest.approx(-0.2, abs=quantum)
            assert states[2].load_fraction == pytest.approx(0.1, abs=0.002)   # -(0.5 x -0.2)
        finally:
            bus.close()


@pytest.mark.parametrize('protocol', PROTOCOLS)
def test_goals_beyond_one_turn_are_clamped_to_the_encoder_range(protocol):
    with DynamixelEmulator(protocol, (1,), return_delay_s=0.0) as emu:
        bus = make(emu, servo_ids=[1], servo_names=['a'], zero_offsets_rad=[math.pi],
                   directions=[1])
        bus.open()
        bus.write_goal_positions({1: 10.0})
        bus.read_states()             # answered after the (unanswered) sync write is applied
        assert emu.read(1, 'goal_position') == ct.ENCODER_MAX
        bus.close()


@pytest.mark.parametrize('protocol', PROTOCOLS)
def test_open_writes_the_return_delay_and_only_when_it_differs(protocol):
    with DynamixelEmulator(protocol, (1, 2)) as emu:        # factory 250 = 500 us
        bus = make(emu, return_delay_s=20e-6)
        bus.open()
        assert emu.read(1, 'return_delay_time') == 10
        bus.set_torque(True)
        bus.close()
        mark = emu.counters['packets']
        bus.open()                     # already configured: no torque change, no writes
        assert bus.read_states()[1].torque_enabled
        since = list(emu.received)[mark - emu.counters['packets']:]
        assert since and all(p.instruction != pk.WRITE for p in since)
        bus.close()


def test_p2_open_maps_the_indirect_data_and_drops_torque_only_to_write_it():
    with DynamixelEmulator('2.0', (1,), return_delay_s=0.0) as emu:
        emu.write(1, 'torque_enable', 1)
        bus = make(emu, servo_ids=[1], servo_names=['a'], zero_offsets_rad=[math.pi],
                   directions=[1])
        bus.open()
        layout = ct.indirect_layout(ct.PROTOCOL2)
        assert emu.read(1, 'indirect_address_1') == ct.PROTOCOL2[layout[0][0]].address
        assert emu.read(1, 'indirect_address_16') == ct.PROTOCOL2['present_temperature'].address
        assert emu.read(1, 'torque_enable') == 0
        bus.close()


def test_latency_timer_warning_names_the_fix(tmp_path):
    with DynamixelEmulator('1.0', (1, 2), return_delay_s=0.0) as emu:
        tty = os.path.basename(os.path.realpath(emu.path))
        timer = tmp_path / 'bus' / 'usb-serial' / 'devices' / tty / 'latency_timer'
        timer.parent.mkdir(parents=True)
        timer.write_text('16\n')
        bus = DynamixelBus(DynamixelConfig(port=emu.path), sysfs_root=tmp_path)
        bus.open()
        [warning] = bus.warnings
        assert '16 ms' in warning
        assert f'echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/latency_timer' in warning
        bus.close()
        timer.write_text('1\n')
        bus.open()
        assert bus.warnings == []
        bus.close()
    assert ftdi_latency_warning('/dev/ttyACM0', tmp_path) is None     # not FTDI: no check


def test_open_errors_are_one_line_and_typed():
    with pytest.raises(PortLostError) as exc:
        DynamixelBus(DynamixelConfig(port='/dev/nonexistent_ttyUSB9')).open()
    assert 'no such port' in one_line(exc)
    with DynamixelEmulator('1.0', (1,), return_delay_s=0.0) as emu:
        with pytest.raises(CommunicationError) as exc:        # servo 2 is not on the bus
            DynamixelBus(DynamixelConfig(port=emu.path)).open()
        assert 'servo 2 does not answer' in one_line(exc)
        with pytest.raises(CommunicationError) as exc:        # wrong protocol
            make(emu, protocol=2.0, servo_ids=[1], servo_names=['a'],
                 zero_offsets_rad=[0.0], directions=[1]).open()
        assert 'protocol 2.0' in one_line(exc)
        emu.write(1, 'model_number', 12)
        with pytest.raises(DeviceError) as exc:
            make(emu, servo_ids=[1], servo_names=['a'], zero_offsets_rad=[0.0],
                 directions=[1]).open()
        assert 'model 12, expected 29' in one_line(exc)


@pytest.mark.parametrize('values,message', [
    ({'baud_rate': 250000}, 'not a rate dynamixel_sdk supports'),
    ({'servo_ids': [1, 1]}, 'duplicate'),
    ({'servo_ids': [1, 2, 3]}, 'servo_names: needs 3 entries'),
    ({'directions': [1, 0]}, 'must be 1 or -1'),
])
def test_config_errors(values, message):
    with pytest.raises(ConfigError, match=message):
        DynamixelBus(DynamixelConfig(**values))


@pytest.mark.parametrize('protocol', PROTOCOLS)
def test_unplug_raises_port_lost_and_the_bus_reopens_on_the_same_link(protocol, tmp_path):
    link = str(tmp_path / 'usb-FTDI_U2D2')
    with DynamixelEmulator(protocol, (1, 2), link_path=link, return_delay_s=0.0) as emu:
        bus = make(emu)
        bus.open()
        bus.read_states()
        emu.unplug()
        with pytest.raises(PortLostError) as exc:
            bus.read_states()
        assert 'port lost' in one_line(exc)
        assert not bus.is_open
        with pytest.raises(PortLostError):
            bus.open()
        emu.replug()
        bus.open()
        assert set(bus.read_states()) == {1, 2}
        bus.close()


@pytest.mark.parametrize('protocol', PROTOCOLS)
def test_hardware_errors_in_words_and_clear_error(protocol):
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        bus = make(emu)
        bus.open()
        bus.set_torque(True)
        emu.inject(2, 'overheating')
        states = bus.read_states()
        assert states[2].errors == ['overheating'] and states[1].errors == []
        assert not states[2].torque_enabled      # P1: torque limit 0; P2: torque off
        emu.inject(2, 'overheating', active=False)
        assert bus.read_states()[2].errors == ['overheating']     # latched
        bus.clear_error(2)
        state = bus.read_states()[2]
        assert state.errors == [] and state.hardware_error == 0
        bus.close()


@pytest.mark.parametrize('protocol', PROTOCOLS)
def test_late_and_mismatched_replies_are_communication_errors(protocol):
    """A reply that comes after the SDK's timeout is read as the answer to the next
    instruction; the bus must report that as a CommunicationError, never crash."""
    rng = random.Random(3)
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        bus = make(emu)
        bus.open()
        failures = 0
        late = (2 * PATIENT_LATENCY_MS + 2) * 1e-3 + 0.03   # after the SDK has given up
        for _ in range(10):
            emu.extra_delay_s = rng.choice([0.0, late])
            try:
                if rng.random() < 0.5:
                    bus.set_torque(False)
                else:
                    bus.read_states()
            except CommunicationError as exc:
                assert '\n' not in str(exc)
                failures += 1
        assert failures > 0
        emu.extra_delay_s = 0.0
        time.sleep(2 * late)
        assert set(bus.read_states()) == {1, 2}
        bus.close()

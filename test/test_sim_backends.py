"""The simulated ServoBus and TensionSensor backends on one shared world."""

from __future__ import annotations

import numpy as np
import pytest
from sim_fakes import FakeModel

from scan_ros.hardware.interfaces import DeviceError, PortLostError
from scan_ros.hardware.sim.backends import SimServoBus, SimTensionSensor
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig, set_shared_rig, shared_rig


@pytest.fixture
def rig():
    clock = ManualClock()
    world = SimulatedRig(SimRigConfig(cable_slack_m=[0.0, 0.02], display_rate_hz=50.0),
                         model=FakeModel(), clock=clock)
    return world


def test_servo_bus_drives_the_world_and_reads_states(rig):
    bus = SimServoBus([1, 2], rig=rig)
    with pytest.raises(DeviceError, match='not open'):
        bus.read_states()
    bus.open()
    assert bus.servo_ids == [1, 2]
    bus.set_torque(True)
    bus.write_goal_positions({1: 0.3})
    rig.clock.advance(0.02)
    moving = bus.read_states()[1]
    assert moving.moving and 0.0 < moving.position_rad < 0.3 and moving.velocity_rad_s > 0
    rig.clock.advance(1.0)
    states = bus.read_states()
    assert states[1].position_rad == pytest.approx(0.3, abs=1e-6)
    assert not states[1].moving and states[1].torque_enabled
    assert states[1].load_fraction > 0 and states[2].load_fraction == 0.0
    assert states[1].voltage_v == 12.0
    bus.set_torque(False, [1])
    assert not bus.read_states()[1].torque_enabled
    with pytest.raises(DeviceError, match='not finite'):
        bus.write_goal_positions({1: float('nan')})
    with pytest.raises(DeviceError, match='servo 5'):
        bus.write_goal_positions({5: 0.0})
    bus.close()
    bus.close()


def test_servo_bus_checks_ids_and_unplug(rig):
    with pytest.raises(DeviceError, match='no servo with id 3'):
        SimServoBus([1, 3], rig=rig).open()
    bus = SimServoBus([1, 2], rig=rig)
    bus.open()
    rig.unplug('servos')
    with pytest.raises(PortLostError):
        bus.read_states()
    with pytest.raises(PortLostError):
        bus.open()
    rig.replug('servos')
    bus.open()
    assert set(bus.read_states()) == {1, 2}


def test_tension_sensor_samples_at_the_display_rate(rig):
    sensor = SimTensionSensor(rig=rig)
    sensor.open()
    assert sensor.channels == ['cable_a', 'cable_b']
    readings = []
    for _ in range(200):  # 1 s of 5 ms polls
        rig.clock.advance(0.005)
        readings += sensor.poll(0.0)
    per_channel = [r for r in readings if r.channel == 'cable_a']
    assert 49 <= len(per_channel) <= 50
    stamps = np.array([r.stamp_s for r in per_channel]) - rig.wall_time(0.0)
    # due every 20 ms; a sample read at a later poll is stamped at that poll (the time its
    # value belongs to), at most one poll (5 ms) after it fell due
    due = 0.02 * np.arange(1, len(stamps) + 1)
    assert np.all(stamps >= due - 1e-6) and np.all(stamps <= due + 0.005 + 1e-6)
    assert sensor.stats.frames == len(readings)


def test_a_late_sample_is_stamped_when_its_value_was_taken(rig):
    """A reader that wakes late (a busy PC) gets the present world's tension: its stamp is
    that time, not the display's due time, or the value would look older than it is."""
    bus, sensor = SimServoBus(rig=rig), SimTensionSensor(['cable_a'], rig=rig)
    bus.open()
    sensor.open()
    bus.set_torque(True)
    bus.write_goal_positions({1: 0.25})
    start = rig.now()
    rig.clock.advance(0.02)                 # the sample falls due at start + 0.02 s ...
    first = sensor.poll(0.0)[-1].stamp_s - rig.wall_time(start)
    assert first == pytest.approx(0.02, abs=1e-6)
    rig.clock.advance(0.035)                # ... the next at start + 0.04 s, read at 0.055 s
    bus.read_states()                       # the servo bus moved the world to 0.055 s
    reading = sensor.poll(0.0)[-1]
    assert reading.stamp_s - rig.wall_time(start) == pytest.approx(0.055, abs=1e-6)
    assert reading.tension_n == pytest.approx(rig.tension_n('cable_a'), abs=0.03)
    assert reading.tension_n > 0.05          # the cable is being pulled: the time matters


def test_servo_pull_raises_the_sensed_tension_and_tare_zeroes(rig):
    bus, sensor = SimServoBus(rig=rig), SimTensionSensor(['cable_a'], rig=rig)
    bus.open()
    sensor.open()
    bus.set_torque(True)
    bus.write_goal_positions({1: 0.25})
    rig.clock.advance(1.0)
    reading = sensor.poll(0.0)[-1]
    assert reading.tension_n == pytest.approx(rig.tension_n('cable_a'), abs=0.03)
    assert reading.tension_n > 1.0
    sensor.tare()
    rig.clock.advance(0.05)
    assert abs(sensor.poll(0.0)[-1].tension_n) < 0.03


def test_unplugged_load_cell_goes_silent_and_comes_back(rig):
    sensor = SimTensionSensor(['cable_a'], rig=rig)
    sensor.open()
    rig.unplug('cable_a')
    rig.clock.advance(0.1)
    assert sensor.poll(0.0) == []
    assert sensor.stats.timeouts == 1
    rig.replug('cable_a')
    rig.clock.advance(0.1)
    assert len(sensor.poll(0.0)) == 1
    assert sensor.stats.reconnects == 1
    with pytest.raises(DeviceError, match="no cable 'cable_x'"):
        SimTensionSensor(['cable_x'], rig=rig).open()


def test_real_clock_poll_waits_for_the_next_sample():
    world = SimulatedRig(SimRigConfig(display_rate_hz=100.0), model=FakeModel())
    sensor = SimTensionSensor(['cable_a'], rig=world)
    sensor.open()
    got = []
    for _ in range(30):
        got += sensor.poll(0.05)
        if got:
            break
    assert got and got[0].tension_n == pytest.approx(0.0, abs=0.05)


def test_backends_default_to_the_shared_rig(rig):
    set_shared_rig(rig)
    try:
        bus, sensor = SimServoBus(), SimTensionSensor()
        assert bus.rig is shared_rig() is sensor.rig is rig
    finally:
        set_shared_rig(None)

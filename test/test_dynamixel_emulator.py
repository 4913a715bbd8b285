"""The Dynamixel emulator driven by the real dynamixel_sdk (and raw bytes through pyserial)."""

from __future__ import annotations

import os
import statistics
import termios
import time

import pytest
import serial
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)
from dynamixel_sdk import PortHandler as StockPortHandler
from servo_testing import patient_sdk  # noqa: F401 - autouse fixture

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import packets as pk

# The SDK's PortHandler spins while it waits for a reply, starving the emulator's thread in
# this same process on a loaded machine; the driver's subclass waits in select() instead.
# Everything else below is stock dynamixel_sdk. The stock handler is checked once too.
from scan_ros.hardware.dynamixel.bus import WaitingPortHandler as PortHandler
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant

P1, P2 = ct.PROTOCOL1, ct.PROTOCOL2


@pytest.fixture
def bus(request):
    """(emulator, PortHandler, PacketHandler) for protocol request.param."""
    protocol = getattr(request, 'param', '1.0')
    emu = DynamixelEmulator(float(protocol), (1, 2), return_delay_s=0.0).start()  # 1.0 or '1.0'
    port = PortHandler(emu.path)
    assert port.openPort()
    yield emu, port, PacketHandler(float(protocol))
    port.closePort()
    emu.stop()


def raw_exchange(path: str, packet: bytes, expect: int, baud: int = 1000000) -> bytes:
    with serial.Serial(path, baud, timeout=0.2) as ser:
        ser.reset_input_buffer()
        ser.write(packet)
        return ser.read(expect)


@pytest.mark.parametrize('bus', ['1.0', '2.0'], indirect=True)
def test_ping_reports_the_model_and_absent_ids_time_out(bus):
    emu, port, ph = bus
    model, result, error = ph.ping(port, 1)
    assert (model, result, error) == (emu.table.model_number, COMM_SUCCESS, 0)
    _, result, _ = ph.ping(port, 9)
    assert result == COMM_RX_TIMEOUT


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_the_stock_port_handler_works_too(protocol):
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        port, ph = StockPortHandler(emu.path), PacketHandler(float(protocol))
        assert port.openPort()
        assert ph.ping(port, 2)[:2] == (emu.table.model_number, COMM_SUCCESS)
        port.closePort()


@pytest.mark.parametrize('bus', ['1.0', '2.0'], indirect=True)
def test_write_read_and_sync_write_move_the_plant(bus):
    emu, port, ph = bus
    t = emu.table
    for dxl_id in (1, 2):
        assert ph.write1ByteTxRx(port, dxl_id, t['torque_enable'].address, 1) == (COMM_SUCCESS, 0)
    value, result, _ = ph.read1ByteTxRx(port, 1, t['torque_enable'].address)
    assert (value, result) == (1, COMM_SUCCESS)
    goal = t['goal_position']
    writer = GroupSyncWrite(port, ph, goal.address, goal.size)
    writer.addParam(1, list((2048 + 300).to_bytes(goal.size, 'little')))
    writer.addParam(2, list((2048 - 200).to_bytes(goal.size, 'little')))
    assert writer.txPacket() == COMM_SUCCESS
    time.sleep(0.2)                     # 55 rpm covers 300 counts (0.46 rad) in 80 ms
    pos = t['present_position']
    data, result, _ = ph.readTxRx(port, 1, pos.address, pos.size)
    assert result == COMM_SUCCESS and int.from_bytes(bytes(data), 'little') == 2048 + 300
    assert emu.read(2, 'present_position') == 2048 - 200
    assert emu.read(1, 'goal_position') == 2048 + 300


def test_p2_sync_read_and_bulk_read_through_the_sdk():
    plant = FiniteSpeedPlant(initial_rad={1: 0.5, 2: -0.25})
    with DynamixelEmulator('2.0', (1, 2), plant=plant, return_delay_s=0.0) as emu:
        port, ph = PortHandler(emu.path), PacketHandler(2.0)
        assert port.openPort()
        pos = P2['present_position']
        reader = GroupSyncRead(port, ph, pos.address, pos.size)
        reader.addParam(1)
        reader.addParam(2)
        assert reader.txRxPacket() == COMM_SUCCESS
        counts = {i: pos.to_count(reader.getData(i, pos.address, pos.size)) for i in (1, 2)}
        assert counts == {1: 2048 + round(0.5 / ct.RAD_PER_COUNT),
                          2: 2048 - round(0.25 / ct.RAD_PER_COUNT)}
        bulk = GroupBulkRead(port, ph)
        bulk.addParam(1, P2['present_temperature'].address, 1)
        bulk.addParam(2, P2['model_number'].address, 2)
        assert bulk.txRxPacket() == COMM_SUCCESS
        assert bulk.getData(1, P2['present_temperature'].address, 1) == 40
        assert bulk.getData(2, P2['model_number'].address, 2) == 30
        port.closePort()


def test_p1_status_errors():
    with DynamixelEmulator('1.0', (1,), return_delay_s=0.0) as emu:
        port, ph = PortHandler(emu.path), PacketHandler(1.0)
        assert port.openPort()
        # range: torque enable only takes 0 or 1
        assert ph.write1ByteTxRx(port, 1, P1['torque_enable'].address, 5) == \
            (COMM_SUCCESS, ct.P1_RANGE)
        assert emu.read(1, 'torque_enable') == 0
        # angle limit: a goal outside CW..CCW is refused and not applied
        ph.write2ByteTxRx(port, 1, P1['cw_angle_limit'].address, 1000)
        ph.write2ByteTxRx(port, 1, P1['ccw_angle_limit'].address, 3000)
        before = emu.read(1, 'goal_position')
        assert ph.write2ByteTxRx(port, 1, P1['goal_position'].address, 500) == \
            (COMM_SUCCESS, ct.P1_ANGLE_LIMIT)
        assert emu.read(1, 'goal_position') == before
        port.closePort()
        # checksum: a corrupted instruction is answered with the checksum bit
        bad = bytearray(pk.encode1(1, pk.READ, bytes([P1['present_position'].address, 2])))
        bad[-1] ^= 0xFF
        reply = raw_exchange(emu.path, bytes(bad), 6)
        assert reply == pk.encode1(1, ct.P1_CHECKSUM)
        # undefined instruction (0x50; P1 has no REBOOT either)
        assert raw_exchange(emu.path, pk.encode1(1, 0x50), 6) == pk.encode1(1, ct.P1_INSTRUCTION)
        assert raw_exchange(emu.path, pk.encode1(1, pk.REBOOT), 6) == \
            pk.encode1(1, ct.P1_INSTRUCTION)
        assert raw_exchange(emu.path, pk.encode1(1, pk.ACTION), 6) == \
            pk.encode1(1, ct.P1_INSTRUCTION)   # ACTION without REG_WRITE
        assert emu.counters['bad_checksum'] == 1


def test_p2_status_errors():
    with DynamixelEmulator('2.0', (1,), return_delay_s=0.0) as emu:
        port, ph = PortHandler(emu.path), PacketHandler(2.0)
        assert port.openPort()
        assert ph.write4ByteTxRx(port, 1, P2['goal_position'].address, 5000) == \
            (COMM_SUCCESS, ct.P2_DATA_LIMIT)            # beyond Max Position Limit
        assert ph.write4ByteTxRx(port, 1, P2['present_position'].address, 0) == \
            (COMM_SUCCESS, ct.P2_ACCESS)                # read-only
        assert ph.write1ByteTxRx(port, 1, P2['status_return_level'].address, 7) == \
            (COMM_SUCCESS, ct.P2_DATA_RANGE)
        assert ph.write2ByteTxRx(port, 1, P2['goal_position'].address, 0) == \
            (COMM_SUCCESS, ct.P2_DATA_LENGTH)           # half of a 4-byte item
        ph.write1ByteTxRx(port, 1, P2['torque_enable'].address, 1)
        assert ph.write1ByteTxRx(port, 1, P2['return_delay_time'].address, 0) == \
            (COMM_SUCCESS, ct.P2_ACCESS)                # EEPROM with torque on
        port.closePort()
        bad = bytearray(pk.encode2(1, pk.PING))
        bad[-1] ^= 0xFF
        assert raw_exchange(emu.path, bytes(bad), 11) == pk.status2(1, ct.P2_CRC)
        assert raw_exchange(emu.path, pk.encode2(1, 0x50), 11) == \
            pk.status2(1, ct.P2_INSTRUCTION)


def test_p1_overload_shuts_down_until_torque_limit_is_rewritten():
    with DynamixelEmulator('1.0', (1, 2), return_delay_s=0.0) as emu:
        port, ph = PortHandler(emu.path), PacketHandler(1.0)
        assert port.openPort()
        ph.write1ByteTxRx(port, 1, P1['torque_enable'].address, 1)
        emu.inject(1, 'overload')
        _, result, error = ph.read1ByteTxRx(port, 1, P1['present_temperature'].address)
        assert result == COMM_SUCCESS and error == ct.P1_OVERLOAD
        assert emu.read(1, 'torque_limit') == 0                  # the shutdown
        assert ph.read1ByteTxRx(port, 2, P1['present_temperature'].address)[2] == 0
        emu.inject(1, 'overload', active=False)                   # cause gone, still latched
        assert ph.read1ByteTxRx(port, 1, P1['present_temperature'].address)[2] == ct.P1_OVERLOAD
        assert ph.write2ByteTxRx(port, 1, P1['torque_limit'].address, 1023)[0] == COMM_SUCCESS
        assert ph.read1ByteTxRx(port, 1, P1['present_temperature'].address)[2] == 0
        port.closePort()


def test_p1_overheating_comes_from_the_plant_temperature():
    plant = FiniteSpeedPlant(temperature_c=85.0)     # above the 80 degC limit
    with DynamixelEmulator('1.0', (1,), plant=plant, return_delay_s=0.0) as emu:
        port, ph = PortHandler(emu.path), PacketHandler(1.0)
        assert port.openPort()
        assert ph.ping(port, 1)[2] & ct.P1_OVERHEATING
        port.closePort()


def test_p2_overload_needs_a_reboot():
    with DynamixelEmulator('2.0', (1,), return_delay_s=0.0) as emu:
        port, ph = PortHandler(emu.path), PacketHandler(2.0)
        assert port.openPort()
        te, hw = P2['torque_enable'].address, P2['hardware_error_status'].address
        ph.write1ByteTxRx(port, 1, te, 1)
        emu.inject(1, 'overload')
        value, result, error = ph.read1ByteTxRx(port, 1, hw)
        assert (value, result) == (ct.P2_HW_OVERLOAD, COMM_SUCCESS)
        assert error == ct.P2_ALERT
        assert ph.read1ByteTxRx(port, 1, te)[0] == 0               # torque dropped
        emu.inject(1, 'overload', active=False)
        assert ph.write1ByteTxRx(port, 1, te, 1) == (COMM_SUCCESS,
                                                     ct.P2_ALERT | ct.P2_RESULT_FAIL)
        assert ph.reboot(port, 1)[0] == COMM_SUCCESS
        assert ph.read1ByteTxRx(port, 1, hw) == (0, COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 1, te, 1) == (COMM_SUCCESS, 0)
        port.closePort()


@pytest.mark.parametrize('bus', ['1.0', '2.0'], indirect=True)
def test_status_return_level(bus):
    emu, port, ph = bus
    t = emu.table
    temp = t['present_temperature'].address
    emu.write(1, 'status_return_level', 1)
    assert ph.write1ByteTxRx(port, 1, t['led'].address, 1)[0] == COMM_RX_TIMEOUT
    assert emu.read(1, 'led') == 1                                  # applied, just silent
    assert ph.read1ByteTxRx(port, 1, temp)[:2] == (40, COMM_SUCCESS)
    emu.write(1, 'status_return_level', 0)
    assert ph.read1ByteTxRx(port, 1, temp)[1] == COMM_RX_TIMEOUT
    if emu.protocol == '2.0':
        assert ph.ping(port, 1)[1] == COMM_SUCCESS                  # PING always answers
    else:   # the SDK's P1 ping also READs the model number, which level 0 silences
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
        port.closePort()
        assert raw_exchange(emu.path, pk.encode1(1, pk.PING), 6) == pk.encode1(1, 0)


def test_p1_bulk_read_answers_in_order_and_a_missing_servo_silences_the_rest():
    with DynamixelEmulator('1.0', (1, 2, 3), return_delay_s=0.0) as emu:
        with serial.Serial(emu.path, 1000000, timeout=0.2) as ser:
            temp = P1['present_temperature'].address
            ser.write(pk.encode1(0xFE, pk.BULK_READ, bytes([0, 1, 3, temp, 1, 1, temp])))
            assert ser.read(14) == pk.encode1(3, 0, bytes([40])) + pk.encode1(1, 0, bytes([40]))
            ser.write(pk.encode1(0xFE, pk.BULK_READ, bytes([0, 1, 1, temp, 1, 7, temp,
                                                            1, 2, temp])))
            assert ser.read(21) == pk.encode1(1, 0, bytes([40]))   # 7 absent: 2 never answers


def _read_time_s(emu: DynamixelEmulator, baud: int, protocol: str, n: int = 7) -> float:
    port, ph = PortHandler(emu.path), PacketHandler(float(protocol))
    assert port.openPort() and port.setBaudRate(baud)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        _, result, _ = ph.read2ByteTxRx(port, 1, emu.table['present_position'].address)
        times.append(time.perf_counter() - t0)
        assert result == COMM_SUCCESS
    port.closePort()
    return statistics.median(times)


@pytest.mark.parametrize('protocol,request_bytes,reply_bytes', [('1.0', 8, 8), ('2.0', 14, 13)])
def test_wire_time_and_return_delay(protocol, request_bytes, reply_bytes):
    baud, delay = 57600, 500e-6                  # the factory settings
    with DynamixelEmulator(protocol, (1,), baud_rate=baud) as emu:
        slow = _read_time_s(emu, baud, protocol)
    expected = (request_bytes + reply_bytes) * 10 / baud + delay   # 3.3 ms (P1)
    assert expected <= slow < expected + 0.03
    with DynamixelEmulator(protocol, (1,), baud_rate=baud, wire_timing=False) as emu:
        fast = _read_time_s(emu, baud, protocol)
    assert fast < slow - 0.5 * expected


def test_bulk_read_waits_for_each_servo_in_turn():
    baud = 1000000
    with DynamixelEmulator('1.0', (1, 2, 3), baud_rate=baud, return_delay_s=500e-6) as emu:
        with serial.Serial(emu.path, baud, timeout=0.5) as ser:
            temp = P1['present_temperature'].address
            request = pk.encode1(0xFE, pk.BULK_READ, bytes([0, 1, 1, temp, 1, 2, temp,
                                                            1, 3, temp]))
            t0 = time.perf_counter()
            ser.write(request)
            assert len(ser.read(21)) == 21
            elapsed = time.perf_counter() - t0
    assert elapsed >= 3 * 500e-6 + (len(request) + 21) * 10 / baud


def test_unplug_removes_the_port_and_replug_repoints_the_link(tmp_path):
    link = str(tmp_path / 'usb-FTDI_U2D2-if00-port0')
    with DynamixelEmulator('1.0', (1,), link_path=link, return_delay_s=0.0) as emu:
        first = os.path.realpath(link)
        port, ph = PortHandler(link), PacketHandler(1.0)
        assert port.openPort() and ph.ping(port, 1)[1] == COMM_SUCCESS
        emu.unplug()
        assert not os.path.lexists(link) and not os.path.exists(first)
        with pytest.raises((serial.SerialException, termios.error)):   # port gone
            ph.ping(port, 1)
        port.closePort()
        with pytest.raises(serial.SerialException):
            PortHandler(link).openPort()
        emu.write(1, 'led', 1)                    # the servo stays powered: state is kept
        emu.replug()
        assert os.path.realpath(link) != link and os.path.exists(link)
        port = PortHandler(link)
        assert port.openPort() and ph.ping(port, 1)[1] == COMM_SUCCESS
        assert ph.read1ByteTxRx(port, 1, P1['led'].address)[0] == 1
        port.closePort()

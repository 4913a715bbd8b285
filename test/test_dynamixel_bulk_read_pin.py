"""Pin of the Protocol 1.0 bulk-read workaround (dynamixel_sdk's GroupBulkRead is broken).

Broken from 3.8.2 on, in both versions the project meets: apt's 4.0.3 on the bench and
PyPI's 4.1.0 (``dev.sh test`` runs this file with each). If the first test fails, that SDK
has been fixed: the workaround in scan_ros/hardware/dynamixel/bus.py (Protocol1BulkRead) may
then go. The others fail if DynamixelBus ever goes back to the SDK's GroupBulkRead on
Protocol 1.0.
"""

from __future__ import annotations

import dynamixel_sdk
import pytest
from dynamixel_sdk import GroupBulkRead, PacketHandler, PortHandler
from servo_testing import patient_sdk  # noqa: F401 - autouse fixture

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import packets as pk
from scan_ros.hardware.dynamixel.bus import DynamixelBus, Protocol1BulkRead, WaitingPortHandler
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator


@pytest.fixture
def emulator():
    with DynamixelEmulator('1.0', (1, 2), return_delay_s=0.0) as emu:
        yield emu


def test_sdk_group_bulk_read_is_broken_on_protocol_1(emulator):
    port = PortHandler(emulator.path)
    assert port.openPort()
    reader = GroupBulkRead(port, PacketHandler(1.0))
    reader.addParam(1, ct.PROTOCOL1['present_position'].address, 2)
    with pytest.raises(TypeError, match='bulkReadTx'):
        reader.txRxPacket()
    port.closePort()


def test_workaround_sends_the_documented_packet_and_keeps_error_bytes(emulator):
    port = WaitingPortHandler(emulator.path)
    assert port.openPort()
    items = [(1, 0x1E, 2), (2, 0x24, 2)]     # id 1: 2 bytes at 0x1E, id 2: 2 bytes at 0x24
    emulator.inject(2, 'overload')
    replies = Protocol1BulkRead(port, PacketHandler(1.0), items).txrx()
    assert emulator.received[-1].raw == bytes.fromhex('FFFFFE09920002011E0202241D')
    assert replies[1] == (bytes(emulator.servos[1].memory[0x1E:0x20]), 0)
    assert replies[2][1] == ct.P1_OVERLOAD
    port.closePort()


def test_dynamixel_bus_never_uses_group_bulk_read_on_protocol_1(emulator, monkeypatch):
    def forbidden(*_args, **_kwargs):
        raise AssertionError('GroupBulkRead used on Protocol 1.0')
    monkeypatch.setattr(dynamixel_sdk.GroupBulkRead, 'txRxPacket', forbidden)
    monkeypatch.setattr(dynamixel_sdk.GroupBulkRead, 'txPacket', forbidden)
    bus = DynamixelBus(DynamixelConfig(port=emulator.path, protocol=1.0))
    bus.open()
    try:
        states = bus.read_states()
        assert set(states) == {1, 2}
        bulk = [p for p in emulator.received if p.instruction == pk.BULK_READ]
        assert bulk and bulk[-1].dxl_id == pk.BROADCAST_ID
        start, length = ct.state_block(ct.PROTOCOL1)
        assert bulk[-1].params == bytes([0, length, 1, start, length, 2, start])
        assert emulator.counters['replies'] >= 2
    finally:
        bus.close()

"""Control tables and packet framing of the MX-28 (P1.0 and P2.0)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
from dynamixel_sdk import protocol1_packet_handler as sdk_p1
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

from scan_ros.hardware.dynamixel import control_table as ct
from scan_ros.hardware.dynamixel import packets as pk

ROOT = Path(__file__).resolve().parent.parent

# (name, address, size) straight from the ROBOTIS e-Manual's MX-28 (Protocol 1.0) and
# MX-28(2.0) control tables (docs/devices.md)
P1_FACTS = [('model_number', 0, 2), ('id', 3, 1), ('baud_rate', 4, 1),
            ('return_delay_time', 5, 1), ('cw_angle_limit', 6, 2), ('ccw_angle_limit', 8, 2),
            ('temperature_limit', 11, 1), ('max_torque', 14, 2), ('status_return_level', 16, 1),
            ('shutdown', 18, 1), ('torque_enable', 24, 1), ('goal_position', 30, 2),
            ('moving_speed', 32, 2), ('torque_limit', 34, 2), ('present_position', 36, 2),
            ('present_velocity', 38, 2), ('present_load', 40, 2), ('present_voltage', 42, 1),
            ('present_temperature', 43, 1), ('moving', 46, 1), ('goal_acceleration', 73, 1)]
P2_FACTS = [('model_number', 0, 2), ('id', 7, 1), ('baud_rate', 8, 1),
            ('return_delay_time', 9, 1), ('operating_mode', 11, 1), ('temperature_limit', 31, 1),
            ('max_position_limit', 48, 4), ('min_position_limit', 52, 4), ('shutdown', 63, 1),
            ('torque_enable', 64, 1), ('status_return_level', 68, 1),
            ('hardware_error_status', 70, 1), ('profile_velocity', 112, 4),
            ('goal_position', 116, 4), ('moving', 122, 1), ('present_load', 126, 2),
            ('present_velocity', 128, 4), ('present_position', 132, 4),
            ('present_voltage', 144, 2), ('present_temperature', 146, 1),
            ('indirect_address_1', 168, 2), ('indirect_address_28', 222, 2),
            ('indirect_data_1', 224, 1), ('indirect_data_28', 251, 1),
            ('indirect_address_29', 578, 2), ('indirect_data_56', 661, 1)]


@pytest.mark.parametrize('table,facts', [(ct.PROTOCOL1, P1_FACTS), (ct.PROTOCOL2, P2_FACTS)])
def test_addresses_and_sizes_match_the_manual(table, facts):
    for name, address, size in facts:
        assert (table[name].address, table[name].size) == (address, size), name
    assert table['model_number'].default == table.model_number


def test_no_two_registers_overlap():
    for table in ct.TABLES.values():
        spans = sorted((r.address, r.address + r.size, n) for n, r in table.registers.items())
        for (_, end, name), (start, _, other) in zip(spans, spans[1:], strict=False):
            assert end <= start, f'{name} overlaps {other}'
        assert spans[-1][1] <= table.memory_size


def test_model_numbers_and_protocol_lookup():
    assert ct.table_for('1.0').model_number == 29
    assert ct.table_for('2.0').model_number == 30
    with pytest.raises(ValueError, match='unknown Dynamixel protocol'):
        ct.table_for('3.0')


def test_p1_sign_bit10_encoding():
    reg = ct.PROTOCOL1['present_load']
    assert reg.to_count(100) == 100              # CCW
    assert reg.to_count(0x400 | 100) == -100     # bit 10 = CW
    assert reg.to_raw(-100) == 0x400 | 100
    assert reg.to_si(0x400 | 500) == pytest.approx(-0.5)
    speed = ct.PROTOCOL1['present_velocity']
    assert speed.to_si(1) == pytest.approx(0.114 * 2 * math.pi / 60)


def test_p2_signed_encoding_and_units():
    pos = ct.PROTOCOL2['present_position']
    assert pos.to_count(0xFFFFFFFF) == -1
    assert pos.to_raw(-2048) == 0xFFFFF800
    assert pos.to_si(2048) == pytest.approx(math.pi)
    assert ct.PROTOCOL2['present_velocity'].to_si(1) == pytest.approx(0.229 * 2 * math.pi / 60)
    assert ct.PROTOCOL2['present_load'].to_si(pos.to_raw(-1000) & 0xFFFF) == pytest.approx(-1.0)
    assert ct.PROTOCOL2['return_delay_time'].to_si(250) == pytest.approx(500e-6)


def test_error_bits_match_the_sdk_and_the_manual():
    assert ct.P1_ANGLE_LIMIT == sdk_p1.ERRBIT_ANGLE == 0x02
    assert ct.P1_OVERHEATING == sdk_p1.ERRBIT_OVERHEAT
    assert ct.P1_OVERLOAD == sdk_p1.ERRBIT_OVERLOAD
    assert ct.P1_CHECKSUM == sdk_p1.ERRBIT_CHECKSUM
    assert ct.P1_INSTRUCTION == sdk_p1.ERRBIT_INSTRUCTION
    assert ct.PROTOCOL1.fault_mask == 0x24 == ct.PROTOCOL1['shutdown'].default
    assert ct.PROTOCOL2['shutdown'].default == 0x34
    assert ct.PROTOCOL2.fault_mask & 0x34 == 0x34
    assert ct.PROTOCOL1.hardware_error_words(0x24) == ['overheating', 'overload']
    assert ct.PROTOCOL2.hardware_error_words(0x21) == ['input voltage out of range', 'overload']
    assert ct.PROTOCOL2.hardware_error_words(0x02) == ['unknown error bits 0x02']
    assert ct.PROTOCOL2.status_error_words(0x83) == ['alert (hardware error status set)',
                                                     'CRC error in the instruction']
    assert ct.PROTOCOL1.status_error_words(0x50) == ['checksum error in the instruction',
                                                     'undefined instruction (or ACTION '
                                                     'without REG_WRITE)']


def test_state_blocks():
    assert ct.state_block(ct.PROTOCOL1) == (24, 23)         # torque_enable .. moving
    start, length = ct.state_block(ct.PROTOCOL2)
    assert (start, length) == (224, 16)
    layout = ct.indirect_layout(ct.PROTOCOL2)
    assert sum(size for _, _, size in layout) == 16
    assert layout[-1] == ('present_temperature', 16, 1)


def test_no_register_address_literals_outside_the_table():
    """Addresses live in control_table.py only: the driver, emulator and node carry none."""
    addresses = {r.address for t in ct.TABLES.values() for r in t.registers.values()
                 if r.address >= 11}
    allowed = {1000, 32768}  # per-mille and the realtime-tick wrap, not addresses
    files = ['scan_ros/hardware/dynamixel/bus.py', 'scan_ros/hardware/dynamixel/emulator.py',
             'scan_ros/control/servo_loop.py', 'scan_ros/nodes/servo_node.py',
             'scan_ros/hardware/dynamixel/servo_modes.py']
    for rel in files:
        tree = ast.parse((ROOT / rel).read_text())
        hits = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
                and type(n.value) is int and n.value in addresses - allowed}
        assert not hits, f'{rel} has address-like literals {sorted(hits)}'


# -- packets -------------------------------------------------------------------------------------

def test_p1_packets_match_the_worked_examples():
    assert pk.encode1(1, pk.PING) == bytes.fromhex('FFFF010201FB')
    assert pk.encode1(1, 0) == bytes.fromhex('FFFF01020 0FC'.replace(' ', ''))
    assert pk.encode1(1, pk.READ, bytes([0x2B, 1])) == bytes.fromhex('FFFF0104022B01CC')
    assert pk.encode1(1, 0, bytes([0x20])) == bytes.fromhex('FFFF01030020DB')
    sync = bytes.fromhex('1E04') + bytes.fromhex('0010005001') + bytes.fromhex('0120026003')
    assert pk.encode1(0xFE, pk.SYNC_WRITE, sync) == \
        bytes.fromhex('FFFFFE0E831E04001000500101200260 0367'.replace(' ', ''))
    bulk = bytes.fromhex('00 02 01 1E 02 02 24'.replace(' ', ''))
    assert pk.encode1(0xFE, pk.BULK_READ, bulk) == bytes.fromhex('FFFFFE0992000201 1E0202241D'
                                                                 .replace(' ', ''))


def test_p2_packets_match_the_worked_examples_and_the_sdk_crc():
    assert pk.encode2(1, pk.PING) == bytes.fromhex('FFFFFD0001030001194E')
    read = pk.encode2(1, pk.READ, bytes.fromhex('84000400'))
    assert read.endswith(bytes.fromhex('1D15'))
    sync_read = pk.encode2(0xFE, pk.SYNC_READ, bytes.fromhex('840004000102'))
    assert sync_read == bytes.fromhex('FFFFFD00FE090082840004000102CEFA')
    sdk = Protocol2PacketHandler()
    data = list(sync_read[:-2])
    assert pk.crc16(bytes(data)) == sdk.updateCRC(0, data, len(data))


def test_p2_byte_stuffing_round_trip():
    params = bytes.fromhex('7400FFFFFD00')
    packet = pk.encode2(1, pk.WRITE, params)
    assert bytes.fromhex('FFFFFDFD') in packet[7:]
    assert packet[5] == 10                         # LEN grows from 9 to 10
    [decoded] = pk.Decoder('2.0').feed(packet)
    assert decoded.valid and decoded.params == params and decoded.instruction == pk.WRITE


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_decoder_survives_garbage_splits_and_bad_checksums(protocol):
    enc = pk.encode1 if protocol == '1.0' else pk.encode2
    good = enc(3, pk.READ, bytes([36, 2]) if protocol == '1.0' else bytes([132, 0, 4, 0]))
    bad = bytearray(good)
    bad[-1] ^= 0x55
    stream = b'\x00\xff\x13garbage\xff' + good + bytes(bad) + good
    decoder = pk.Decoder(protocol)
    out = []
    for i in range(0, len(stream), 3):            # arrives in 3-byte pieces
        out += decoder.feed(stream[i:i + 3])
    assert [p.valid for p in out] == [True, False, True]
    assert all(p.dxl_id == 3 and p.instruction == pk.READ for p in out)
    assert decoder.discarded > 0

"""The emulated line: baud rates (a UART model), write counting, modes, a mixed bus."""

from __future__ import annotations

import random
import time

import pytest
import serial
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler
from servo_testing import patient_sdk  # noqa: F401 - autouse fixture

from scan_ros.hardware.dynamixel import packets as pk
from scan_ros.hardware.dynamixel.bus import WaitingPortHandler
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.pty_pair import PtyPair
from scan_ros.hardware.uart import line_baud, reframe

RNG = random.Random(11)
DATA = bytes(RNG.randrange(256) for _ in range(300))


def answers(handler, port, dxl_id: int, attempts: int = 3) -> int | None:
    """The model number from a PING, tried again if a loaded machine stalled the emulator."""
    for _ in range(attempts):
        model, result, _ = handler.ping(port, dxl_id)
        if result == COMM_SUCCESS:
            return model
    return None


# -- the UART model -------------------------------------------------------------------------

@pytest.mark.parametrize('sent,heard', [(57600, 2e6 / 35), (115200, 2e6 / 17),
                                        (9600, 2e6 / 208), (19200, 2e6 / 104),
                                        (1e6, 1e6 * 1.025), (1e6, 1e6 * 0.975)])
def test_rates_within_a_uart_tolerance_pass_every_byte(sent, heard):
    assert reframe(DATA, sent, heard) == DATA
    assert reframe(DATA, heard, sent) == DATA


@pytest.mark.parametrize('sent,heard', [(1e6, 57600), (57600, 1e6), (9600, 19200),
                                        (115200, 57600), (4e6, 9600), (57600, 9600),
                                        (1e6, 1e6 * 1.1)])
def test_other_rates_garble_the_bytes(sent, heard):
    assert reframe(DATA, sent, heard) != DATA


@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_no_ping_survives_a_wrong_rate_as_a_valid_packet(protocol):
    """What a servo hears from a scan's pings at the wrong rates: never a valid packet."""
    encode = pk.encode1 if protocol == '1.0' else pk.encode2
    pings = b''.join(encode(i, pk.PING) for i in range(32))
    rates = (9600, 57600, 115200, 1000000, 3000000)
    for sent in rates:
        for heard in rates:
            if sent != heard:
                packets = pk.Decoder(protocol).feed(reframe(pings, sent, heard))
                assert not [p for p in packets if p.valid], (sent, heard)


def test_line_baud_reads_what_the_driver_set_on_the_pty():
    pty = PtyPair()
    try:
        for baud in (9600, 57600, 1000000, 3000000):
            with serial.Serial(pty.path, baud, timeout=0):
                assert line_baud(pty.master_fd) == baud
    finally:
        pty.close()


# -- the emulator at the wrong rate ---------------------------------------------------------

@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_a_servo_answers_only_at_its_own_baud_rate(protocol):
    with DynamixelEmulator(protocol, (1,), baud_rate=57600) as emu:
        port, handler = WaitingPortHandler(emu.path), PacketHandler(float(protocol))
        try:
            for baud in (1000000, 115200, 9600):
                assert port.setBaudRate(baud)
                assert handler.ping(port, 1)[1] == COMM_RX_TIMEOUT, baud
            assert emu.counters['wrong_baud_bytes'] > 0 and emu.counters['replies'] == 0
            assert port.setBaudRate(57600)           # the P1 servo really runs at 57 142
            assert answers(handler, port, 1) == emu.table.model_number
        finally:
            port.closePort()


def test_baud_register_matches_the_line_rate():
    with DynamixelEmulator('1.0', (1,), baud_rate=115200) as emu:
        assert emu.read(1, 'baud_rate') == 16 and emu.line_rate == pytest.approx(2e6 / 17)
    with DynamixelEmulator('2.0', (1,), baud_rate=4000000) as emu:
        assert emu.read(1, 'baud_rate') == 6 and emu.line_rate == 4e6


# -- write counting and modes ----------------------------------------------------------------

@pytest.mark.parametrize('protocol', ['1.0', '2.0'])
def test_write_instructions_are_counted_reads_and_pings_are_not(protocol):
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        port, handler = WaitingPortHandler(emu.path), PacketHandler(float(protocol))
        assert port.openPort()
        try:
            handler.ping(port, 1)
            handler.readTxRx(port, 1, 0, 4)
            handler.ping(port, 7)                     # nobody there
            assert emu.counters['write_instructions'] == 0
            handler.write1ByteTxRx(port, 1, emu.table['led'].address, 1)
            handler.write1ByteTxOnly(port, 9, emu.table['led'].address, 1)  # absent id too
            handler.readTxRx(port, 1, 0, 4)
            assert emu.counters['write_instructions'] == 2
        finally:
            port.closePort()


@pytest.mark.parametrize('protocol,mode', [('1.0', 'wheel'), ('2.0', 'velocity'),
                                           ('2.0', 'pwm')])
def test_goal_positions_do_nothing_in_wheel_velocity_and_pwm_mode(protocol, mode):
    with DynamixelEmulator(protocol, (1, 2), return_delay_s=0.0) as emu:
        start = emu.position_rad(1)
        emu.set_mode(1, mode)
        for servo in (1, 2):
            emu.write(servo, 'torque_enable', 1)
            emu.write(servo, 'goal_position', emu.read(servo, 'goal_position') + 400)
        time.sleep(0.3)
        assert emu.position_rad(1) == pytest.approx(start, abs=0.01)
        assert emu.position_rad(2) > start + 0.3                   # position mode moves


def test_attach_puts_a_second_firmware_on_the_same_port():
    p1 = DynamixelEmulator('1.0', (1,), baud_rate=57600, return_delay_s=0.0)
    p2 = DynamixelEmulator('2.0', (2,), baud_rate=1000000, return_delay_s=0.0)
    with p1.attach(p2):
        assert p2.path == p1.path
        port = WaitingPortHandler(p1.path)
        try:
            assert port.setBaudRate(57600)
            assert answers(PacketHandler(1.0), port, 1) == 29
            assert PacketHandler(2.0).ping(port, 2)[1] == COMM_RX_TIMEOUT   # wrong baud
            assert port.setBaudRate(1000000)
            assert answers(PacketHandler(2.0), port, 2) == 30
            assert PacketHandler(1.0).ping(port, 1)[1] == COMM_RX_TIMEOUT
        finally:
            port.closePort()
    with pytest.raises(RuntimeError):
        p2.start()

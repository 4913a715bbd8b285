"""The continuous bit-level serial line the display emulator uses for a wrong baud rate."""

from __future__ import annotations

import time

import serial

from scan_ros.hardware.loadcell.emulator import LoadCellEmulator, SettableTensionSource
from scan_ros.hardware.uart import UartLine, char_bits

FRAME = b'ST,GS,+  1.234kg\r\n'


def test_character_on_the_wire():
    assert char_bits(0x53) == (0, 1, 1, 0, 0, 1, 0, 1, 0, 1)          # 'S', LSB first
    assert char_bits(0x53, 'even', 2) == (0, 1, 1, 0, 0, 1, 0, 1, 0, 0, 1, 1)
    assert char_bits(0x53, 'odd')[-2:] == (1, 1)


def test_same_rate_gives_the_bytes_back_in_any_slicing():
    line = UartLine(9600)
    end = 0.0
    for i in range(20):
        end = line.send(FRAME, 0.02 * i)
    got = b''.join(line.receive(9600, t) for t in (0.005, 0.1, 0.2501, end + 0.01))
    assert got == FRAME * 20
    back_to_back = UartLine(4800)
    back_to_back.send(FRAME * 5, 0.0)
    assert back_to_back.receive(4800, 1.0) == FRAME * 5


def test_receiver_is_causal():
    line = UartLine(1200)               # one character = 8.33 ms
    line.send(b'AB', 0.0)
    assert line.receive(1200, 0.005) == b''            # 'A' not complete yet
    assert line.receive(1200, 0.0085) == b'A'
    assert line.receive(1200, 0.02) == b'B'


def test_other_rates_give_framing_garbage():
    for rx in (1200, 2400, 4800, 19200, 38400, 115200):
        line = UartLine(9600)
        for i in range(10):
            line.send(FRAME, 0.03 * i)
        got = line.receive(rx, 1.0)
        assert got and FRAME not in got, rx
    fast = UartLine(9600)
    fast.send(b'\x00', 0.0)
    # at twelve times the rate a 9600-baud start bit plus zero bits read as 0x00 bytes
    assert set(fast.receive(115200, 1.0)) == {0}


def test_emulator_resamples_at_the_rate_the_driver_set():
    source = SettableTensionSource({'cable_a': 1.0})
    # asked for 200 frames/s, which 9600 baud cannot carry
    with LoadCellEmulator(source, 'cable_a', fmt='ascii_line', rate_hz=200.0,
                          baud=9600) as emu:
        with serial.Serial(emu.path, 4800, timeout=0) as port:
            time.sleep(0.05)
            assert emu.listener_baud() == 4800
            port.reset_input_buffer()
            time.sleep(0.4)
            wrong = port.read(4096)
            port.baudrate = 9600
            time.sleep(0.05)
            port.reset_input_buffer()
            start = time.monotonic()
            time.sleep(0.6)
            right = port.read(4096)
            seconds = time.monotonic() - start
    assert wrong and b'ST,GS,' not in wrong
    assert right.count(b'ST,GS,+  0.102kg\r\n') >= 5
    # 18-byte frames take 18.75 ms at 9600 baud: at most 53 a second
    assert right.count(b'\r\n') <= (seconds + 0.05) * 54

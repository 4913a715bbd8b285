"""Load-cell frame parsers: the indicator manuals' examples (docs/devices.md), malformed
input, chunking."""

from __future__ import annotations

import math
import random

import pytest

from scan_ros.hardware.loadcell.emulator import (
    encode_ascii_line,
    encode_xk3190_eq,
    encode_xk3190_stx,
)
from scan_ros.hardware.loadcell.parsers import (
    CHECKSUM,
    MALFORMED,
    AsciiLineParser,
    Frame,
    FrameError,
    ModbusReplyParser,
    RegisterFormat,
    Xk3190EqualsParser,
    Xk3190StxParser,
    make_parser,
    modbus_crc16,
    modbus_read_request,
    with_crc,
    xor_checksum,
)
from scan_ros.hardware.loadcell.units import (
    STANDARD_GRAVITY,
    Calibration,
    canonical_unit,
    from_newtons,
    to_newtons,
)


def frames(events):
    return [e for e in events if isinstance(e, Frame)]


def errors(events, kind=None):
    return [e for e in events if isinstance(e, FrameError) and (kind is None or e.kind == kind)]


def feed_bytewise(parser, data: bytes):
    out = []
    for i in range(len(data)):
        out += parser.feed(data[i:i + 1])
    return out


# ---- units ---------------------------------------------------------------------------------

def test_units_convert_to_newtons():
    assert to_newtons(1.0, 'kg') == pytest.approx(9.80665)
    assert to_newtons(500.0, 'g') == pytest.approx(4.903325)
    assert to_newtons(2.5, 'N') == 2.5
    assert to_newtons(1.0, 'lb') == pytest.approx(4.4482216152605)
    assert to_newtons(0.002, 'kN') == pytest.approx(2.0)
    assert from_newtons(to_newtons(1.234, 'kg'), 'kg') == pytest.approx(1.234)
    assert STANDARD_GRAVITY == 9.80665
    assert canonical_unit('KG') == 'kg' and canonical_unit('n') == 'N'
    assert canonical_unit('lbs') == 'lb' and canonical_unit('furlong') is None


def test_calibration_scale_offset_tare():
    cal = Calibration(scale=2.0, offset_n=0.5)
    assert cal.apply(1.0) == pytest.approx(2.5)
    cal.tare(1.0)
    assert cal.apply(1.0) == pytest.approx(0.0)
    assert cal.apply(2.0) == pytest.approx(2.0)
    with pytest.raises(ValueError, match='overload'):
        cal.tare(math.inf)


# ---- ascii_line ------------------------------------------------------------------------------

def test_selleton_kern_status_lines():
    p = AsciiLineParser()
    out = p.feed(b'ST,GS,+  5.12kg\r\nUS,NT,-0001.23 N\r\nST,GS,+0123456  kg\r\n'
                 b'ST,GS,+  5.12KG\r\n')
    assert out == [Frame(5.12, 'kg', True, False), Frame(-1.23, 'N', False, True),
                   Frame(123456.0, 'kg', True, False), Frame(5.12, 'kg', True, False)]
    assert (p.frames, p.malformed, p.checksum_failures) == (4, 0, 0)


def test_overload_lines_read_infinite():
    p = AsciiLineParser()
    out = p.feed(b'OL,GS,+       \r\nOL,GS,-      \r\n')
    assert [f.value for f in out] == [math.inf, -math.inf]
    assert all(f.overload and f.stable is False for f in out)


@pytest.mark.parametrize('line, value, unit', [
    (b'+12.34', 12.34, None), (b'12.34', 12.34, None), (b'-0.5 N', -0.5, 'N'),
    (b'  +  7 g', 7.0, 'g'), (b'wn-0000.1kg', -0.1, 'kg'), (b'.25lb', 0.25, 'lb'),
    (b'GS 3.50 kN', 3.5, 'kN'), (b'+1.000 lbs', 1.0, 'lb'),
])
def test_ascii_unit_and_number_variants(line, value, unit):
    out = AsciiLineParser().feed(line + b'\n')
    assert len(out) == 1 and isinstance(out[0], Frame)
    assert out[0].value == pytest.approx(value) and out[0].unit == unit


def test_a12e_xor_checksum_worked_example():
    line = bytes.fromhex('57 47 30 30 34 2E 31 33 39 6B 67 33 44 0D 0A')   # WG004.139kg3D
    assert xor_checksum(line[:11]) == 0x3D
    p = AsciiLineParser('xor_hex')
    assert p.feed(line) == [Frame(4.139, 'kg', None, False)]
    out = p.feed(b'WG004.139kg3E\r\nWG004.139kgZZ\r\nW\r\n')
    assert [e.kind for e in out] == [CHECKSUM, MALFORMED, MALFORMED]
    assert 'checksum' in out[0].message.lower()
    assert (p.frames, p.checksum_failures, p.malformed) == (1, 1, 2)


@pytest.mark.parametrize('junk', [
    b'hello world', b'ST,GS,+', b'XX,GS,+1.0kg', b'1.2 parsecs', b'1.2.3', b'+-1',
    b'\xff\xfe\x00\x81', b'ST,GS,+ 5.12kg kg',
])
def test_ascii_garbage_is_counted_not_raised(junk):
    p = AsciiLineParser()
    out = p.feed(junk + b'\r\n' + b'+1.5 N\r\n')
    assert len(errors(out, MALFORMED)) == 1
    assert frames(out) == [Frame(1.5, 'N')]
    assert '\n' not in errors(out)[0].message


def test_ascii_partial_lines_any_chunking():
    stream = b''.join(encode_ascii_line(v, 'kg', 3) for v in (1.0, -2.25, 3.5)) * 5
    for chunk in (1, 2, 3, 7, 16, len(stream)):
        p = AsciiLineParser()
        out = []
        for i in range(0, len(stream), chunk):
            out += p.feed(stream[i:i + chunk])
        assert [f.value for f in frames(out)] == [1.0, -2.25, 3.5] * 5
        assert not errors(out)


def test_ascii_truncated_line_then_good_line():
    p = AsciiLineParser()
    out = p.feed(b'ST,GS,+  5.1')        # the rest never comes: the next frame follows
    assert out == []
    out = p.feed(b'ST,GS,+  5.12kg\r\n')
    assert len(errors(out, MALFORMED)) == 1 and frames(out) == []
    assert frames(p.feed(b'ST,GS,+  5.12kg\r\n')) == [Frame(5.12, 'kg', True, False)]


def test_ascii_flood_without_line_ends_is_bounded():
    p = AsciiLineParser(max_line=64)
    rng = random.Random(1)
    reported = []
    for _ in range(200):
        chunk = bytes(rng.choice(b'0123456789+-. ABCkgN') for _ in range(512))
        reported += p.feed(chunk)
        assert len(p._buf) <= 64
    assert len(errors(reported, MALFORMED)) == 1    # one overlong line, reported once
    out = p.feed(b'\r\n+2.0 N\r\n')
    assert frames(out) == [Frame(2.0, 'N')]


def test_ascii_random_bytes_never_raise():
    rng = random.Random(7)
    p = AsciiLineParser('xor_hex')
    for _ in range(300):
        p.feed(rng.randbytes(rng.randrange(1, 200)))
    assert p.malformed + p.checksum_failures > 0
    assert len(p._buf) <= 128


def test_ascii_encoder_round_trip_all_styles():
    for style in ('status', 'a12e', 'plain'):
        for checksum in (False, True):
            p = AsciiLineParser('xor_hex' if checksum or style == 'a12e' else 'none')
            line = encode_ascii_line(-3.125, 'kg', 3, style=style, checksum=checksum,
                                     stable=False, net=True)
            (frame,) = p.feed(line)
            assert frame.value == pytest.approx(-3.125) and frame.unit == 'kg', (style, line)


def test_ascii_unknown_checksum_mode_is_rejected():
    with pytest.raises(ValueError, match='checksum'):
        AsciiLineParser('crc32')


# ---- XK3190 format 0 (STX/ETX) -------------------------------------------------------------

CAPTURE_1560 = bytes.fromhex('02 2B 30 30 31 35 36 30 30 31 39 03')


def test_xk3190_stx_worked_example():
    assert xor_checksum(CAPTURE_1560[1:9]) == 0x19
    p = Xk3190StxParser()
    assert p.feed(CAPTURE_1560) == [Frame(1560.0)]
    assert feed_bytewise(Xk3190StxParser(), CAPTURE_1560 * 3) == [Frame(1560.0)] * 3
    assert encode_xk3190_stx(1560.0, 0) == CAPTURE_1560


def test_xk3190_stx_decimals_sign_and_round_trip():
    p = Xk3190StxParser()
    assert p.feed(encode_xk3190_stx(-12.345, 3)) == [Frame(-12.345)]
    assert p.feed(encode_xk3190_stx(0.5, 4)) == [Frame(0.5)]


def test_xk3190_stx_bad_checksum_truncation_and_garbage():
    p = Xk3190StxParser()
    bad_sum = CAPTURE_1560[:9] + b'18' + CAPTURE_1560[11:]
    truncated = CAPTURE_1560[:6]
    no_etx = CAPTURE_1560[:11] + b'X'
    bad_digits = b'\x02+00A5600' + b'19\x03'
    stream = (bad_sum + CAPTURE_1560 + truncated + CAPTURE_1560 + b'garbage!' + CAPTURE_1560
              + no_etx + b'\r\n' + CAPTURE_1560 + bad_digits + CAPTURE_1560)
    out = p.feed(stream)
    assert frames(out) == [Frame(1560.0)] * 5
    assert len(errors(out, CHECKSUM)) == 1
    assert len(errors(out, MALFORMED)) == 4         # truncated, garbage, no ETX, bad digits
    assert (p.frames, p.checksum_failures, p.malformed) == (5, 1, 4)


def test_xk3190_stx_garbage_flood_reported_once_and_bounded():
    p = Xk3190StxParser()
    rng = random.Random(3)
    out = []
    for _ in range(100):
        out += p.feed(bytes(b for b in rng.randbytes(1024) if b != 0x02))
        assert len(p._buf) < 12
    assert len(errors(out)) == 1
    assert p.feed(CAPTURE_1560) == [Frame(1560.0)]


# ---- XK3190 formats 1 and 2 ('=') ----------------------------------------------------------

def test_reversed_equals_worked_examples():
    p = Xk3190EqualsParser(reversed_digits=True)
    # a frame is complete when the next one starts (or a line end follows)
    assert p.feed(b'=000.3000=000.3000=00.1000-=00.1000-') == \
        [Frame(3.0), Frame(3.0), Frame(-1.0)]
    assert p.feed(b'=') == [Frame(-1.0)]
    assert encode_xk3190_eq(3.0, 3, True) == b'=000.3000'
    assert encode_xk3190_eq(-1.0, 2, True) == b'=00.1000-'
    assert feed_bytewise(Xk3190EqualsParser(True), b'=000.3000' * 4 + b'\r\n') == \
        [Frame(3.0)] * 4


def test_forward_equals_worked_examples():
    p = Xk3190EqualsParser(reversed_digits=False)
    assert p.feed(b'=0003.000=-0001.00=') == [Frame(3.0), Frame(-1.0)]
    assert encode_xk3190_eq(3.0, 3, False) == b'=0003.000'


def test_reversed_equals_malformed_and_truncated():
    p = Xk3190EqualsParser(True)
    out = p.feed(b'=000.3' + b'=000.3000' + b'=0A0.3000' + b'=000.300x' + b'zz'
                 + b'=000.3000' + b'=000.3000' + b'zz' + b'=000.3000=')
    assert frames(out) == [Frame(3.0)] * 3
    # truncated, letter, bad sign, the frame the first 'zz' follows (the 'zz' right after
    # a bad frame is taken as its remains and not counted twice)
    assert len(errors(out, MALFORMED)) == 4
    assert len(p._buf) < 9


def test_equals_frame_with_a_byte_too_many_is_not_taken_shifted():
    # -0.208 with one '0' duplicated: the first 9 bytes would read +0.208 (sign '0')
    p = Xk3190EqualsParser(True)
    out = p.feed(b'=802.0000-=802.000-=')
    assert frames(out) == [Frame(-0.208)]
    assert 'followed by' in errors(out, MALFORMED)[0].message
    p = Xk3190EqualsParser(False)             # '=0000.116' with a '0' duplicated
    assert frames(p.feed(b'=00000.116=0000.116=')) == [Frame(0.116)]


def test_reversed_equals_no_decimal_point():
    assert Xk3190EqualsParser(True).feed(encode_xk3190_eq(1234.0, 0, True) + b'=') == \
        [Frame(1234.0)]


# ---- Modbus RTU ----------------------------------------------------------------------------

@pytest.mark.parametrize('args, expected', [
    ((1, 3, 0, 2), '01 03 00 00 00 02 C4 0B'),     # Flintec FT-13 read weight
    ((1, 3, 2, 1), '01 03 00 02 00 01 25 CA'),     # status
    ((1, 3, 3, 2), '01 03 00 03 00 02 34 0B'),     # tare
])
def test_modbus_request_worked_examples(args, expected):
    assert modbus_read_request(*args) == bytes.fromhex(expected)


def test_modbus_request_checks_arguments():
    for bad in ((0, 3, 0), (248, 3, 0), (1, 6, 0), (1, 3, 70000)):
        with pytest.raises(ValueError):
            modbus_read_request(*bad)
    assert modbus_read_request(1, 4, 30)[1] == 4


@pytest.mark.parametrize('fmt, reply, value', [
    (RegisterFormat('float32', 'ABCD'), '01 03 04 41 45 70 A4 DB A1', 12.34),
    (RegisterFormat('float32', 'CDAB'), '01 03 04 70 A4 41 45 50 B3', 12.34),
    (RegisterFormat('int32', 'ABCD', 2), '01 03 04 00 00 04 D2 78 AE', 12.34),
    (RegisterFormat('int32', 'ABCD', 2), '01 03 04 FF FF FB 2E 39 3B', -12.34),
])
def test_modbus_reply_worked_examples(fmt, reply, value):
    data = bytes.fromhex(reply)
    assert modbus_crc16(data[:-2]) == data[-2] | data[-1] << 8
    p = ModbusReplyParser(fmt)
    p.expect(1, 3)
    (frame,) = p.feed(data)
    assert frame.value == pytest.approx(value, rel=1e-6)
    assert not p.waiting
    p.expect(1, 3)
    assert frames(feed_bytewise(p, data))[0].value == pytest.approx(value, rel=1e-6)


@pytest.mark.parametrize('order', ['ABCD', 'CDAB', 'BADC', 'DCBA'])
@pytest.mark.parametrize('value_type', ['int32', 'float32'])
def test_register_format_round_trip(order, value_type):
    fmt = RegisterFormat(value_type, order, 3)
    for value in (0.0, 1.5, -7.25, 1234.567):
        assert fmt.decode(fmt.encode(value)) == pytest.approx(value, rel=1e-6)
    assert RegisterFormat('int32', 'ABCD', 0).encode(1e12) == b'\x7f\xff\xff\xff'


def test_modbus_bad_crc_exception_wrong_slave_and_stray():
    fmt = RegisterFormat('int32', 'ABCD', 2)
    good = bytes.fromhex('01 03 04 00 00 04 D2 78 AE')
    p = ModbusReplyParser(fmt)
    p.expect(1, 3)
    assert errors(p.feed(good[:-1] + b'\x00'), CHECKSUM)
    p.expect(1, 3)
    (err,) = p.feed(bytes.fromhex('01 83 02') + bytes.fromhex('C0 F1'))
    assert err.kind == MALFORMED and 'exception 2' in err.message
    p.expect(1, 3)
    out = p.feed(bytes.fromhex('01 06 00 00'))      # answered another function
    assert errors(out, MALFORMED) and not p.waiting
    p.expect(1, 3)
    out = p.feed(bytes.fromhex('01 03 02 00 00'))   # wrong byte count
    assert errors(out, MALFORMED) and not p.waiting
    p.expect(2, 3)
    out = p.feed(b'\xff\xee' + good.replace(b'\x01', b'\x02', 1))   # noise, then a reply
    assert len(errors(out, MALFORMED)) == 1        # the noise; the reply's CRC is wrong now
    assert len(errors(out, CHECKSUM)) == 1
    assert p.feed(b'late bytes') and p.feed(b'more') == []   # stray reported once
    assert p.malformed >= 4


def test_modbus_request_echo_is_skipped():
    request = modbus_read_request(1, 3, 0)
    reply = bytes.fromhex('01 03 04 00 00 04 D2 78 AE')
    p = ModbusReplyParser(RegisterFormat('int32', 'ABCD', 2))
    p.expect(1, 3, 2, request)
    assert feed_bytewise(p, request + reply) == [Frame(12.34)]
    p.expect(1, 3, 2, request)                      # no echo this time
    assert p.feed(reply) == [Frame(12.34)]
    assert p.malformed == 0


def test_modbus_parser_bounded_when_reply_never_starts():
    p = ModbusReplyParser(RegisterFormat())
    p.expect(5, 3)
    for _ in range(50):
        p.feed(bytes(range(6, 200)))
        assert len(p._buf) <= 256


def test_make_parser_names():
    assert isinstance(make_parser('ascii_line', 'xor_hex'), AsciiLineParser)
    assert isinstance(make_parser('xk3190_stx'), Xk3190StxParser)
    assert isinstance(make_parser('modbus_rtu'), ModbusReplyParser)
    with pytest.raises(ValueError, match='unknown load-cell format'):
        make_parser('morse')


# ---- overload, format by format (issue 9, item 6) -----------------------------------------

def test_a12e_overload_frame_is_overload():
    body = b'WG     OLkg'                   # blanks and OL in the weight field, A12E manual
    line = body + f'{xor_checksum(body):02X}'.encode() + b'\r\n'
    (frame,) = AsciiLineParser('xor_hex').feed(line)
    assert frame.overload and frame.value == math.inf and frame.unit == 'kg'
    assert frame.net is False
    (net,) = AsciiLineParser('xor_hex').feed(encode_ascii_line(0.0, 'kg', 3, style='a12e',
                                                               net=True, overload=True))
    assert net.overload and net.net is True
    assert encode_ascii_line(0.0, 'kg', 3, style='a12e', overload=True).startswith(body)


@pytest.mark.parametrize('line, value', [
    (b'OL,GS,+       ', math.inf), (b'OL,NT,-       ', -math.inf),     # Selleton / Kern
    (b'OL', math.inf), (b'-OL', -math.inf), (b'OL kg', math.inf),     # plain displays
    (b'OL,GS,+  5.00kg', math.inf),             # the status word says it, whatever follows
])
def test_ascii_overload_lines(line, value):
    (frame,) = AsciiLineParser().feed(line + b'\r\n')
    assert frame.overload and frame.value == value


@pytest.mark.parametrize('line', [b'OLD 1.0', b'GOAL', b'ST,GS,+  5.00kg', b'xOL'])
def test_text_with_ol_in_it_is_not_an_overload(line):
    out = AsciiLineParser().feed(line + b'\r\n')
    assert not any(isinstance(e, Frame) and e.overload for e in out)


def test_xk3190_formats_have_no_overload_frame_and_reject_letters():
    assert errors(Xk3190EqualsParser(True).feed(b'=LO.----0='))
    assert errors(Xk3190EqualsParser(False).feed(b'=0---OL--='))
    body = b'+  OL  3'
    frame = b'\x02' + body + f'{xor_checksum(body):02X}'.encode() + b'\x03'
    assert errors(Xk3190StxParser().feed(frame), MALFORMED)


@pytest.mark.parametrize('fmt, data, value', [
    (RegisterFormat('float32', 'ABCD'), b'\x7f\x80\x00\x00', math.inf),
    (RegisterFormat('float32', 'CDAB'), b'\x00\x00\xff\x80', -math.inf),
    (RegisterFormat('int32', 'ABCD', 2), b'\x7f\xff\xff\xff', math.inf),
    (RegisterFormat('int32', 'CDAB', 2), b'\x00\x00\x80\x00', -math.inf),
])
def test_modbus_overload_is_infinite_or_int32_limit(fmt, data, value):
    p = ModbusReplyParser(fmt)
    p.expect(1, 3)
    (frame,) = p.feed(with_crc(b'\x01\x03\x04' + data))
    assert frame.overload and frame.value == value
    assert fmt.encode(value) == data                 # the emulator saturates the same way


def test_modbus_nan_is_malformed():
    p = ModbusReplyParser(RegisterFormat('float32', 'ABCD'))
    p.expect(1, 3)
    (err,) = p.feed(with_crc(b'\x01\x03\x04\x7f\xc0\x00\x00'))
    assert err.kind == MALFORMED and 'NaN' in err.message

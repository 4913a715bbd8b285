"""tension_probe against the display emulator: every family at rates other than 9600, a
silent port, an unsupported stream, a stream at the wrong rate, bad input (issue 11).

The emulator has a baud rate of its own (``baud=``): at another rate the probe receives
the bit-level resampling a UART would (scan_ros/hardware/uart.py, UartLine).
"""

from __future__ import annotations

import json

import pytest

from scan_ros.cli import tension_probe
from scan_ros.config import load_section
from scan_ros.hardware.loadcell.config import TensionNodeConfig
from scan_ros.hardware.loadcell.emulator import LoadCellEmulator, SettableTensionSource
from scan_ros.hardware.loadcell.parsers import RegisterFormat

KG = 9.80665
JSON_KEYS = {'format', 'baud', 'parity', 'unit', 'decimals', 'rate_hz', 'last_n', 'modbus',
             'candidates', 'seconds'}


@pytest.fixture
def display():
    made = []

    def make(channel='cable_a', **kwargs):
        source = SettableTensionSource({'cable_a': 3.1416, 'cable_b': 1.5})
        emu = LoadCellEmulator(source, channel, rate_hz=50.0, **kwargs).start()
        made.append(emu)
        return emu
    yield make
    for emu in made:
        emu.stop()


def run(capsys, *args):
    code = tension_probe.main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def probe_json(capsys, emu, *args):
    code, out, err = run(capsys, '--port', emu.path, '--json', *args)
    result = json.loads(out)
    assert set(result) == JSON_KEYS
    return code, result, err


@pytest.mark.parametrize('display_kwargs, expect', [
    (dict(fmt='ascii_line', baud=19200),
     dict(format='ascii_line', checksum='none', unit='kg', decimals=3)),
    (dict(fmt='ascii_line', ascii_style='a12e', baud=4800),
     dict(format='ascii_line', checksum='xor_hex', unit='kg', decimals=3)),
    (dict(fmt='ascii_line', ascii_style='plain', unit='N', decimals=2, baud=38400),
     dict(format='ascii_line', checksum='none', unit='N', decimals=2)),
    (dict(fmt='xk3190_stx', decimals=2, baud=1200),
     dict(format='xk3190_stx', checksum='none', unit='kg', decimals=2)),
    (dict(fmt='xk3190_eq_reversed', baud=19200),
     dict(format='xk3190_eq_reversed', checksum='none', unit='kg', decimals=3)),
    (dict(fmt='xk3190_eq', decimals=1, unit='N', baud=4800),
     dict(format='xk3190_eq', checksum='none', unit='kg', decimals=1)),
], ids=lambda v: '-'.join(str(x) for x in v.values()) if isinstance(v, dict) else v)
def test_every_streaming_family(display, capsys, display_kwargs, expect):
    emu = display(**display_kwargs)
    code, result, err = probe_json(capsys, emu)
    assert code == 0, err
    assert result['baud'] == display_kwargs['baud'] and result['parity'] == 'none'
    assert result['seconds'] <= 20.0
    for key in ('format', 'unit', 'decimals'):
        assert result[key] == expect[key], key
    best = result['candidates'][0]
    assert best['fits'] and best['format'] == expect['format']
    assert best['checksum'] == expect['checksum'] and best['consecutive'] >= 5
    shown_unit = display_kwargs.get('unit', 'kg')
    decimals = display_kwargs.get('decimals', 3)
    shown = round(3.1416 / (KG if shown_unit == 'kg' else 1.0), decimals)
    # a frame without a unit is read in kg, as tension_node's default does
    assumed = KG if expect['unit'] == 'kg' else 1.0
    assert result['last_n'] == pytest.approx(shown * assumed, rel=1e-6)
    assert 5.0 < result['rate_hz'] <= 55.0
    assert result['modbus'] is None


@pytest.mark.parametrize('register_format, baud', [
    (RegisterFormat('float32', 'CDAB'), 19200),
    (RegisterFormat('int32', 'ABCD', 2), 2400),
])
def test_modbus_slaves_and_layout(display, capsys, register_format, baud):
    emu = display(None, fmt='modbus_rtu', baud=baud, register_format=register_format,
                  slaves={4: {0: 'cable_a'}, 7: {0: 'cable_b'}}, functions=(4,))
    code, result, err = probe_json(capsys, emu)
    assert code == 0, err
    assert result['format'] == 'modbus_rtu' and result['baud'] == baud
    assert result['modbus'] == {'slave_id': 4, 'function': 4, 'register': 0,
                                'value_type': register_format.value_type,
                                'word_order': register_format.word_order}
    if register_format.value_type == 'float32':
        assert result['last_n'] == pytest.approx(round(3.1416 / KG, 3) * KG, rel=1e-5)
    else:
        assert result['last_n'] is None        # the decimals are not on the bus
    slaves = {c['slave_id'] for c in result['candidates'] if c['layout']}
    assert slaves == {4, 7}
    # function 3 is answered with an exception: that found the slaves too
    assert any(c['exception'] == 1 for c in result['candidates'])


def test_text_report_and_parameter_block_load(display, capsys, tmp_path):
    emu = display(fmt='xk3190_stx', baud=4800)
    code, out, _ = run(capsys, '--port', emu.path)
    assert code == 0
    assert 'identified: xk3190_stx at 4800 baud' in out
    assert 'the same display gives framing garbage' in out        # at 9600 and 19200
    assert 'assumed: the frames name none' in out
    yaml_text = out[out.index('/**/tension_node:'):]
    path = tmp_path / 'probe.yaml'
    path.write_text(yaml_text)
    cfg = load_section(TensionNodeConfig, path, 'tension_node')
    cfg.validate()
    assert (cfg.format, cfg.baud, cfg.ports, cfg.channels) == \
        ('xk3190_stx', 4800, [emu.path], ['cable_a'])


def test_stream_at_the_wrong_rate_is_recognised(display, capsys):
    emu = display(fmt='ascii_line', baud=9600)
    code, out, _ = run(capsys, '--port', emu.path, '--baud', '4800', '19200')
    assert code == 1
    assert 'nothing fits' in out
    assert 'do the bytes look like characters' in out and 'another baud' in out
    assert 'hex at' in out


def test_unsupported_stream(display, capsys):
    emu = display(fmt='ascii_line', baud=9600,
                  damage=lambda i, frame: b'@W  +0001.234 kg#\r\n')
    code, out, _ = run(capsys, '--port', emu.path, '--seconds', '1')
    assert code == 1
    assert 'no supported format' in out
    assert 'at 9600 baud the bytes look like characters' in out
    assert '@W  +0001.234 kg#' in out and '40 57 20 20' in out        # text and hex
    code, result, _ = probe_json(capsys, emu, '--seconds', '1', '--baud', '9600')
    assert code == 1 and result['format'] is None


def test_silent_port(display, capsys):
    emu = display(None, fmt='modbus_rtu', slaves={20: {0: 'cable_a'}})    # not polled
    code, out, _ = run(capsys, '--port', emu.path, '--baud', '9600', '19200',
                       '--modbus-ids', '1-3')
    assert code == 1
    assert ('no byte arrived at 9600 baud, and no Modbus slave (ids 1-3, functions 3 and 4) '
            'answered at 9600, 19200 baud') in out
    code, result, _ = probe_json(capsys, emu, '--baud', '9600', '--modbus-ids', '1-2')
    assert code == 1 and result['format'] is None and result['candidates'] == []


class NowAndThenOverloaded(SettableTensionSource):
    """1 N, and every 20th frame beyond the display's range."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def tension_n(self, channel, now_s):
        self.calls += 1
        return 50.0 if self.calls % 20 == 0 else 1.0


def test_overload_and_flags_are_reported(display, capsys):
    emu = display(fmt='ascii_line', ascii_style='a12e', overload_n=2.0, baud=9600)
    code, out, _ = run(capsys, '--port', emu.path, '--baud', '9600')
    # only overload frames: no value template to lock onto, said plainly
    assert code == 1 and 'the display reports overload' in out
    emu.source = NowAndThenOverloaded()
    code, out, _ = run(capsys, '--port', emu.path, '--baud', '9600', '--seconds', '2')
    assert code == 0 and 'overload seen' in out and 'no overload seen' not in out
    emu.source = SettableTensionSource({'cable_a': 1.0})
    code, result, _ = probe_json(capsys, emu, '--baud', '9600')
    assert code == 0 and result['last_n'] == pytest.approx(round(1.0 / KG, 3) * KG)
    assert not result['candidates'][0]['overload_seen']


@pytest.mark.parametrize('args, message', [
    ([], 'the following arguments are required: --port'),
    (['--port', 'x', '--baud', 'fast'], '--baud: expected an integer'),
    (['--port', 'x', '--parity', 'mark'], "invalid choice: 'mark'"),
    (['--port', 'x', '--seconds', '0'], '--seconds: must be 0.1 to 60'),
    (['--port', 'x', '--modbus-ids', '5-2'], '--modbus-ids: need 1 <= A <= B <= 247'),
    (['--port', '/nonexistent/ttyUSB9'], '/nonexistent/ttyUSB9: cannot open'),
])
def test_bad_input_is_one_line_exit_2(capsys, args, message):
    code, out, err = run(capsys, *args)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('tension_probe: error: '), err
    assert message in lines[0]

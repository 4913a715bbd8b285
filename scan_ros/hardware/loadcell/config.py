"""Configuration of the serial load-cell backend (tension_node parameters, docs/interfaces.md)."""

from __future__ import annotations

import os
from dataclasses import dataclass

from scan_ros import names
from scan_ros.config import ConfigError, setting
from scan_ros.hardware.loadcell.gate import CONFIRM_MODES
from scan_ros.hardware.loadcell.parsers import (
    CHECKSUMS,
    CONTINUOUS_FORMATS,
    FORMATS,
    VALUE_TYPES,
    WORD_ORDERS,
)
from scan_ros.hardware.loadcell.units import UNITS


@dataclass
class SerialTensionConfig:
    """Ports, framing and calibration of the force displays.

    ``ports`` holds one port per channel (one display each, any format), or a single
    port for an RS-485 bus on which every channel is a Modbus slave (``modbus_rtu``).
    Per-channel lists (``scale``, ``offset_n``, ``modbus_slave_ids``, ``modbus_registers``)
    have one entry per channel, in the order of ``channels``.
    """

    channels: list[str] = setting(
        list(names.CABLE_NAMES), 'cable name of each load-cell channel, in order',
        read_only=True)
    ports: list[str] = setting(
        ['/dev/ttyUSB1', '/dev/ttyUSB2'],
        'serial port of each channel, or one RS-485 port shared by all channels with '
        'modbus_rtu; use stable /dev/serial/by-id/... paths', read_only=True)
    baud: int = setting(9600, 'baud rate of the display(s)', low=300, high=921600,
                        read_only=True)
    parity: str = setting('none', 'parity (8 data bits)', choices=('none', 'even', 'odd'),
                          read_only=True)
    stop_bits: int = setting(1, 'stop bits', low=1, high=2, read_only=True)
    format: str = setting('ascii_line', 'frame format of the display (see Formats)',
                          choices=FORMATS,
                          read_only=True)
    checksum: str = setting('none', 'ascii_line: xor_hex = two ASCII-hex digits end '
                            'each line, the XOR of the bytes before them',
                            choices=CHECKSUMS, read_only=True)
    unit: str = setting('kg', 'unit the display shows when a frame names none (a unit '
                        'in the frame wins); kg and lb mean kgf and lbf. Quote N in '
                        'YAML: unquoted N reads as false',
                        choices=UNITS, read_only=True)
    scale: list[float] = setting([1.0, 1.0], 'per-channel gain on the force in N',
                                 low=-1000.0, high=1000.0)
    offset_n: list[float] = setting([0.0, 0.0], 'per-channel offset added after the gain [N]',
                                    low=-10000.0, high=10000.0)
    modbus_slave_ids: list[int] = setting([1, 2], 'modbus_rtu: slave id of each channel',
                                          low=1, high=247, read_only=True)
    modbus_registers: list[int] = setting(
        [0, 0], 'modbus_rtu: first register of the value pair of each channel',
        low=0, high=65534, read_only=True)
    modbus_function: int = setting(3, 'modbus_rtu: 3 = holding, 4 = input registers',
                                   low=3, high=4, read_only=True)
    modbus_value_type: str = setting('int32', 'modbus_rtu: register pair as an int32 scaled '
                                     'by modbus_decimals, or an IEEE float32',
                                     choices=VALUE_TYPES, read_only=True)
    modbus_word_order: str = setting('ABCD', 'modbus_rtu: byte order of the pair, '
                                     'ABCD = high word first', choices=WORD_ORDERS,
                                     read_only=True)
    modbus_decimals: int = setting(2, 'modbus_rtu int32: decimals the value is scaled by',
                                   low=0, high=6, read_only=True)
    poll_hz: float = setting(20.0, 'modbus_rtu: reads per second of each channel',
                             low=0.1, high=500.0)
    response_timeout_s: float = setting(0.1, 'modbus_rtu: wait this long for a reply',
                                        low=0.002, high=5.0)
    template_frames: int = setting(
        10, 'frames in a row with one layout (length, fields, decimals, sign, unit) before '
        'that layout is trusted; frames in any other layout are rejected', low=2, high=100,
        read_only=True)
    max_rate_n_s: float = setting(
        50.0, 'fastest a cable tension can change [N/s]: servo_node\'s speed limit x spool '
        'radius x cable stiffness (1.5 rad/s x 0.01 m x 3000 N/m = 45 on the SCAN bench); a '
        'reading is published only when it agrees with the frame before it this closely, so '
        'an undetectable flipped bit can be at most this rate x the frame interval off; a '
        'cable that truly changes faster reads as stale until it slows (servo_node then '
        'holds)', low=0.1, high=1e6, read_only=True)
    confirm: str = setting(
        'jumps', 'jumps: only readings beyond max_rate_n_s wait for a confirming frame; '
        'changes: every new value waits for a second frame with the same value (catches '
        'flipped bits without a checksum; the display must send each value twice)',
        choices=CONFIRM_MODES, read_only=True)
    frame_timeout_s: float = setting(
        1.0, 'no frame on a channel for this long counts a timeout', low=0.01, high=60.0)
    reconnect_min_s: float = setting(0.5, 'first retry after a port is lost',
                                     low=0.01, high=60.0)
    reconnect_max_s: float = setting(5.0, 'longest retry interval (doubling back-off)',
                                     low=0.01, high=600.0)

    @property
    def modbus(self) -> bool:
        return self.format == 'modbus_rtu'

    def validate(self) -> None:
        """Cross-field checks; raises :class:`ConfigError` with a one-line message."""
        n = len(self.channels)
        if n == 0:
            raise ConfigError('channels: at least one channel is needed')
        if len(set(self.channels)) != n or not all(self.channels):
            raise ConfigError(f'channels: names must be unique and non-empty: {self.channels}')
        if self.format in CONTINUOUS_FORMATS and len(self.ports) != n:
            raise ConfigError(f'ports: {self.format} needs one port per channel '
                              f'({n} channels, {len(self.ports)} ports)')
        if self.modbus and len(self.ports) not in (1, n):
            raise ConfigError(f'ports: modbus_rtu needs one bus port or one port per channel '
                              f'({n} channels, {len(self.ports)} ports)')
        if not all(self.ports):
            raise ConfigError('ports: empty port name')
        if not self.modbus:
            self._check_one_display_per_port()
        for key in ('scale', 'offset_n') + (('modbus_slave_ids', 'modbus_registers')
                                            if self.modbus else ()):
            if len(getattr(self, key)) != n:
                raise ConfigError(f'{key}: needs one entry per channel ({n}), '
                                  f'got {len(getattr(self, key))}')
        if self.modbus:
            seen = set()
            for i in range(n):
                key = (self.port_of(i), self.modbus_slave_ids[i], self.modbus_registers[i])
                if key in seen:
                    raise ConfigError(f'{self.channels[i]}: slave {key[1]} register {key[2]} '
                                      f'on {key[0]} is used twice')
                seen.add(key)
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ConfigError('reconnect_max_s is below reconnect_min_s')

    def _check_one_display_per_port(self) -> None:
        """A streaming display has a port of its own: the same device twice never reads."""
        seen: dict[str, int] = {}
        for i, port in enumerate(self.ports):
            device = os.path.realpath(port)
            if device in seen:
                j = seen[device]
                same = port if port == self.ports[j] else f'{self.ports[j]} and {port} ({device})'
                raise ConfigError(f'ports: {same} is given for both {self.channels[j]} and '
                                  f'{self.channels[i]}; each display needs its own port '
                                  f'(only modbus_rtu slaves share one bus)')
            seen[device] = i

    def port_of(self, index: int) -> str:
        """The port channel ``index`` is on."""
        return self.ports[0] if len(self.ports) == 1 else self.ports[index]


@dataclass
class TensionNodeConfig(SerialTensionConfig):
    """All tension_node parameters: the node's own and the serial backend's.

    Loadable without ROS: ``load_section(TensionNodeConfig, path, 'tension_node')``.
    """

    backend: str = setting('serial', 'serial: the pyserial sensor built from the '
                           'parameters below; sim: the simulated rig\'s sensor injected '
                           'in-process', choices=('serial', 'sim'),
                           read_only=True)
    poll_timeout_s: float = setting(0.05, 'longest wait of the reader thread per poll',
                                    low=0.001, high=1.0, read_only=True)
    stale_after_s: float = setting(0.5, 'diagnostics WARN when a channel has had no reading '
                                   'for this long', low=0.01, high=60.0)
    diagnostics_period_s: float = setting(1.0, 'diagnostics period', low=0.05, high=60.0,
                                          read_only=True)

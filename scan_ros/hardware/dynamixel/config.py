"""Configuration of a Dynamixel bus (loaded through :mod:`scan_ros.config`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from scan_ros.config import ConfigError, setting

# Rates dynamixel_sdk's PortHandler accepts (getCFlagBaud, the same list in 4.0.3 and 4.1.0);
# anything else fails.
SDK_BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
                  1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000)


@dataclass
class DynamixelConfig:
    """One RS-485 bus of MX-28 servos behind a USB adapter."""

    port: str = setting('/dev/ttyUSB0', 'serial port of the bus; prefer a stable '
                        '/dev/serial/by-id/... path so a replugged adapter is found again',
                        read_only=True)
    baud_rate: int = setting(1000000, 'bus baud rate [bit/s]; must match the servos and be a '
                             'rate dynamixel_sdk accepts (57600, 115200, 1000000, 2000000, '
                             '3000000, ...; not 250000 or 2250000)',
                             low=9600, high=4000000, read_only=True)
    protocol: float = setting(1.0, 'Dynamixel protocol: 1.0 (stock MX-28 firmware) or 2.0 '
                              '(MX-28(2.0) firmware)', low=1.0, high=2.0, read_only=True)
    servo_ids: list = setting([1, 2], 'servo ids, in cable order (cable_a, cable_b)',
                              low=0, high=252, read_only=True)
    servo_names: list = setting(['servo_a', 'servo_b'], 'joint names of the servos, in the '
                                'order of servo_ids', read_only=True)
    zero_offsets_rad: list = setting([math.pi, math.pi], 'raw shaft angle (encoder count x '
                                     '2 pi/4096) that is 0 rad for each servo',
                                     low=-20.0, high=20.0, read_only=True)
    directions: list = setting([1, 1], '+1 or -1 per servo: sign that makes a positive angle '
                               'pull the cable in', low=-1, high=1, read_only=True)
    return_delay_s: float = setting(0.0, 'return delay time written to every servo at start '
                                    '(2 us steps; 0 is fastest)', low=0.0, high=508e-6,
                                    read_only=True)
    bus_watchdog_s: float = setting(0.1, 'Protocol 2.0 Bus Watchdog, armed at start: a servo '
                                    'that receives no packet for this long (process killed, '
                                    'USB cable pulled) stops by itself and holds; 20 ms '
                                    'steps, 0 = off. Protocol 1.0 servos have none [s]',
                                    low=0.0, high=2.54, read_only=True)

    def check(self) -> None:
        """Cross-field checks the per-field ranges cannot express (raises ConfigError)."""
        n = len(self.servo_ids)
        if n == 0:
            raise ConfigError('servo_ids: at least one servo is needed')
        if len(set(self.servo_ids)) != n:
            raise ConfigError(f'servo_ids: duplicate ids in {self.servo_ids}')
        for key in ('servo_names', 'zero_offsets_rad', 'directions'):
            if len(getattr(self, key)) != n:
                raise ConfigError(f'{key}: needs {n} entries (one per servo id), '
                                  f'got {len(getattr(self, key))}')
        if any(d not in (1, -1) for d in self.directions):
            raise ConfigError(f'directions: each must be 1 or -1, got {self.directions}')
        if self.baud_rate not in SDK_BAUD_RATES:
            raise ConfigError(f'baud_rate: {self.baud_rate} is not a rate dynamixel_sdk '
                              f'supports ({", ".join(str(b) for b in SDK_BAUD_RATES)})')
        if self.protocol not in (1.0, 2.0):
            raise ConfigError(f'protocol: {self.protocol} is neither 1.0 nor 2.0')
        if self.protocol == 2.0 and max(self.servo_ids) > 252:
            raise ConfigError('servo_ids: protocol 2.0 ids go up to 252')
        if 0.0 < self.bus_watchdog_s < 0.02:
            raise ConfigError(f'bus_watchdog_s: {self.bus_watchdog_s:g} s is shorter than the '
                              "watchdog's 20 ms step (0 turns it off)")

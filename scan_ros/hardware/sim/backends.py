"""Simulated backends of the HAL: the servo bus and the load cells of a SimulatedRig.

In one process every node that picks the ``sim`` backend gets the process's shared rig
(:func:`shared_rig`), so the servo node pulls the cable whose tension the tension node reads.
A device unplugged with ``rig.unplug('servos')`` or ``rig.unplug('cable_a')`` raises
:class:`PortLostError` (servos) or goes silent (load cell) until ``rig.replug``.
"""

from __future__ import annotations

import math
import time

from scan_ros.hardware.interfaces import (
    DeviceError,
    PortLostError,
    ServoBus,
    ServoState,
    TensionReading,
    TensionSensor,
    TensionStats,
)
from scan_ros.hardware.sim.world import SimulatedRig, shared_rig

SERVO_DEVICE = 'servos'


class SimServoBus(ServoBus):
    """The rig's servos as a ServoBus (shaft angles in rad, 0 = the rig's zero)."""

    def __init__(self, servo_ids: list[int] | None = None,
                 rig: SimulatedRig | None = None) -> None:
        self._rig = rig
        self._ids = list(servo_ids) if servo_ids is not None else None
        self._open = False

    @property
    def rig(self) -> SimulatedRig:
        if self._rig is None:
            self._rig = shared_rig()
        return self._rig

    @property
    def servo_ids(self) -> list[int]:
        return list(self._ids) if self._ids is not None else self.rig.servo_ids

    def open(self) -> None:
        rig = self.rig
        if not rig.plugged(SERVO_DEVICE):
            raise PortLostError('simulated servo bus: unplugged')
        missing = [i for i in self.servo_ids if i not in rig.servo_ids]
        if missing:
            raise DeviceError(f'simulated servo bus: no servo with id {missing[0]} '
                              f'(the rig has {", ".join(map(str, rig.servo_ids))})')
        self._open = True

    def close(self) -> None:
        self._open = False

    def _check(self) -> SimulatedRig:
        if not self._open:
            raise DeviceError('simulated servo bus: not open')
        rig = self.rig
        if not rig.plugged(SERVO_DEVICE):
            self._open = False
            raise PortLostError('simulated servo bus: unplugged')
        return rig

    def _ids_of(self, servo_ids: list[int] | None) -> list[int]:
        ids = self.servo_ids if servo_ids is None else list(servo_ids)
        unknown = [i for i in ids if i not in self.servo_ids]
        if unknown:
            raise DeviceError(f'simulated servo bus: servo {unknown[0]} is not configured')
        return ids

    def set_torque(self, enabled: bool, servo_ids: list[int] | None = None) -> None:
        rig = self._check()
        for sid in self._ids_of(servo_ids):
            rig.set_torque(sid, enabled)

    def set_speed_limit(self, speed_rad_s: float) -> None:
        rig = self._check()
        for sid in self.servo_ids:
            rig.set_speed_limit(sid, speed_rad_s if speed_rad_s > 0 else None)

    def write_goal_positions(self, goals_rad: dict[int, float]) -> None:
        rig = self._check()
        self._ids_of(list(goals_rad))
        for sid, goal in goals_rad.items():
            if not math.isfinite(goal):
                raise DeviceError(f'simulated servo bus: servo {sid} goal is not finite')
        for sid, goal in goals_rad.items():
            rig.set_goal_rad(sid, float(goal))

    def read_states(self) -> dict[int, ServoState]:
        rig = self._check()
        states = {}
        for sid in self.servo_ids:
            plant = rig.servo_state(sid)
            goal = rig.goal_rad(sid)
            torque = rig.torque_enabled(sid)
            states[sid] = ServoState(
                servo_id=sid, position_rad=plant.position_rad,
                velocity_rad_s=plant.velocity_rad_s, load_fraction=plant.load_fraction,
                voltage_v=plant.voltage_v, temperature_c=plant.temperature_c,
                torque_enabled=torque,
                moving=torque and abs(goal - plant.position_rad) > 1.5e-3)  # ~1 encoder count
        return states


class SimTensionSensor(TensionSensor):
    """The rig's load cells, sampled like a force display at ``rate_hz`` per channel.

    ``poll`` returns the samples that came due since the last call; on the real clock it
    waits up to ``timeout_s`` for the next one, on a manual clock it never waits. A
    reading is stamped with the world time its value belongs to (see
    :meth:`SimulatedRig.sample_load_cells`).
    """

    def __init__(self, channels: list[str] | None = None, rig: SimulatedRig | None = None,
                 rate_hz: float | None = None) -> None:
        self._rig = rig
        self._channels = list(channels) if channels is not None else None
        self._rate_hz = rate_hz
        self._open = False
        self._next_s: float = 0.0
        self._tare: dict[str, float] = {}
        self._stats = TensionStats()
        self._lost: set[str] = set()

    @property
    def rig(self) -> SimulatedRig:
        if self._rig is None:
            self._rig = shared_rig()
        return self._rig

    @property
    def channels(self) -> list[str]:
        return list(self._channels) if self._channels is not None else list(self.rig.cables)

    @property
    def period_s(self) -> float:
        rate = self._rate_hz or self.rig.config.display_rate_hz
        return 1.0 / rate

    def open(self) -> None:
        rig = self.rig
        unknown = [c for c in self.channels if c not in rig.cables]
        if unknown:
            raise DeviceError(f'simulated load cell: no cable {unknown[0]!r} '
                              f'(the rig has {", ".join(rig.cables)})')
        lost = [c for c in self.channels if not rig.plugged(c)]
        if lost:
            raise PortLostError(f'simulated load cell {lost[0]}: unplugged')
        self._next_s = rig.now() + self.period_s
        self._lost.clear()
        self._open = True

    def close(self) -> None:
        self._open = False

    @property
    def stats(self) -> TensionStats:
        return self._stats

    def poll(self, timeout_s: float) -> list[TensionReading]:
        if not self._open:
            raise DeviceError('simulated load cell: not open')
        rig = self.rig
        now = rig.now()
        if now < self._next_s and rig.real_time and timeout_s > 0:
            time.sleep(min(timeout_s, self._next_s - now))
            now = rig.now()
        readings: list[TensionReading] = []
        period = self.period_s
        if now < self._next_s:
            return readings
        # Samples missed by a slow caller are dropped, as a display's serial buffer would
        # overflow; only the latest due sample is read.
        missed = int((now - self._next_s) // period)
        sample_t = self._next_s + missed * period
        self._next_s = sample_t + period
        plugged = []
        for channel in self.channels:
            if not rig.plugged(channel):
                if channel not in self._lost:
                    self._lost.add(channel)
                    self._stats.timeouts += 1
                continue
            if channel in self._lost:
                self._lost.discard(channel)
                self._stats.reconnects += 1
            plugged.append(channel)
        if not plugged:
            return readings
        # Stamped with the time the values belong to: the due time, or later when this
        # thread woke late and the world had moved on (a busy PC); the due time would make
        # a fresh value look up to tens of milliseconds older than it is.
        taken_t, values = rig.sample_load_cells(plugged, sample_t)
        for channel in plugged:
            self._stats.frames += 1
            readings.append(TensionReading(
                channel=channel, tension_n=values[channel] - self._tare.get(channel, 0.0),
                stamp_s=rig.wall_time(taken_t), stable=None))
        return readings

    def tare(self, channels: list[str] | None = None) -> None:
        """Zero channels at their present reading (mean of a few samples, like a display)."""
        rig = self.rig
        for channel in channels or self.channels:
            samples = [rig.measured_tension_n(channel) for _ in range(8)]
            self._tare[channel] = sum(samples) / len(samples)

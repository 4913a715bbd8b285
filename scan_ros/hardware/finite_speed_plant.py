"""A standalone servo plant: the shaft slews toward its goal at a finite speed.

Enough physics for driver tests and benchmarks without the simulated rig: no cable, no
tension. The load reported is a linear spring about ``spring_zero_rad`` so a test can see a
load that grows as the shaft moves; the temperature and voltage are constants that a test
may change (to provoke an overheating error, say).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from scan_ros.hardware.interfaces import ServoPlant, ServoPlantState

MX28_NO_LOAD_SPEED_RAD_S = 55.0 * 2.0 * math.pi / 60.0  # 55 rpm at 12 V


@dataclass
class _Shaft:
    position_rad: float
    last_s: float | None = None
    velocity_rad_s: float = 0.0


class FiniteSpeedPlant(ServoPlant):
    """Every servo moves toward its goal at ``speed_rad_s`` while torque is on.

    Angles are whatever frame the caller uses (the emulator passes the shaft angle relative
    to its ``plant_zero_rad``). Thread-safe: tests read and change it while an emulator runs.
    """

    def __init__(self, speed_rad_s: float = MX28_NO_LOAD_SPEED_RAD_S,
                 initial_rad: dict[int, float] | float = 0.0, load_per_rad: float = 0.0,
                 spring_zero_rad: float = 0.0, temperature_c: float = 40.0,
                 voltage_v: float = 12.0) -> None:
        self.speed_rad_s = speed_rad_s
        self._initial = initial_rad
        self.load_per_rad = load_per_rad
        self.spring_zero_rad = spring_zero_rad
        self.temperature_c = temperature_c
        self.voltage_v = voltage_v
        self._shafts: dict[int, _Shaft] = {}
        self._limits: dict[int, float] = {}
        self._lock = threading.Lock()

    def _shaft(self, servo_id: int) -> _Shaft:
        shaft = self._shafts.get(servo_id)
        if shaft is None:
            start = (self._initial.get(servo_id, 0.0) if isinstance(self._initial, dict)
                     else float(self._initial))
            shaft = self._shafts[servo_id] = _Shaft(start)
        return shaft

    def position(self, servo_id: int) -> float:
        with self._lock:
            return self._shaft(servo_id).position_rad

    def set_position(self, servo_id: int, position_rad: float) -> None:
        """Move the shaft by hand (as if pushed with torque off)."""
        with self._lock:
            self._shaft(servo_id).position_rad = position_rad

    def set_speed_limit(self, servo_id: int, speed_rad_s: float | None) -> None:
        with self._lock:
            if speed_rad_s is None:
                self._limits.pop(servo_id, None)
            else:
                self._limits[servo_id] = float(speed_rad_s)

    def update(self, servo_id: int, goal_rad: float, torque_on: bool,
               now_s: float) -> ServoPlantState:
        with self._lock:
            shaft = self._shaft(servo_id)
            dt = 0.0 if shaft.last_s is None else max(0.0, now_s - shaft.last_s)
            shaft.last_s = now_s
            velocity = 0.0
            if torque_on and dt > 0.0:
                error = goal_rad - shaft.position_rad
                speed = min(self.speed_rad_s, self._limits.get(servo_id, math.inf))
                step = min(abs(error), speed * dt)
                shaft.position_rad += math.copysign(step, error)
                velocity = math.copysign(step / dt, error) if step > 0 else 0.0
            elif torque_on:
                velocity = shaft.velocity_rad_s
            shaft.velocity_rad_s = velocity
            load = 0.0
            if torque_on:
                load = max(-1.0, min(1.0, self.load_per_rad
                                     * (shaft.position_rad - self.spring_zero_rad)))
            return ServoPlantState(position_rad=shaft.position_rad, velocity_rad_s=velocity,
                                   load_fraction=load, temperature_c=self.temperature_c,
                                   voltage_v=self.voltage_v)

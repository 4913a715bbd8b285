"""Device interfaces the nodes program against; real and simulated backends implement them.

All quantities are SI: rad, rad/s, N, V, degrees Celsius (REP 103), seconds.
Backends raise :class:`DeviceError` subclasses with a one-line message naming the problem;
they never block longer than their configured timeouts.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field


class DeviceError(RuntimeError):
    """A device-level failure (one line, names the device and the problem)."""


class PortLostError(DeviceError):
    """The serial port disappeared or cannot be opened (unplugged, renumbered, permissions)."""


class CommunicationError(DeviceError):
    """A transaction failed: no status packet, corrupt reply, checksum error."""


@dataclass
class ServoState:
    """One servo's state read in one cycle."""

    servo_id: int
    position_rad: float
    velocity_rad_s: float = 0.0
    load_fraction: float = 0.0          # present load as a fraction of max torque, signed
    voltage_v: float = 0.0
    temperature_c: float = 0.0
    hardware_error: int = 0             # raw error bits of the servo's protocol
    errors: list[str] = field(default_factory=list)  # hardware_error in words
    torque_enabled: bool = False
    moving: bool = False
    watchdog_tripped: bool = False      # P2: its bus watchdog had stopped it (bus re-armed it)


class ServoBus(abc.ABC):
    """All servos on one bus. Positions are shaft angles in rad (0 rad = the configured zero)."""

    @abc.abstractmethod
    def open(self) -> None:
        """Open the port and check every configured servo answers (raises DeviceError)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Close the port; safe to call twice or after a failed open."""

    @property
    @abc.abstractmethod
    def servo_ids(self) -> list[int]:
        """The configured servo ids, in cable order."""

    @abc.abstractmethod
    def set_torque(self, enabled: bool, servo_ids: list[int] | None = None) -> None:
        """Enable or disable torque on the given servos (all by default)."""

    @abc.abstractmethod
    def write_goal_positions(self, goals_rad: dict[int, float]) -> None:
        """One synchronised write of goal shaft angles [rad]."""

    @abc.abstractmethod
    def read_states(self) -> dict[int, ServoState]:
        """One group read of every servo's state."""

    def clear_error(self, servo_id: int) -> None:  # noqa: B027 - optional for backends
        """Recover a servo after a shutdown error (P1: rewrite torque limit; P2: reboot)."""

    def set_speed_limit(self, speed_rad_s: float) -> None:  # noqa: B027 - optional
        """The fastest every servo may turn toward its goal [rad/s], enforced by the servo
        itself (0 = its maximum). Backends without such a limit ignore it."""


@dataclass
class TensionReading:
    """One cable-tension sample."""

    channel: str        # cable name, e.g. 'cable_a'
    tension_n: float    # after the channel's scale, offset and tare
    stamp_s: float      # time.time() when the frame was complete
    stable: bool | None = None  # the display's stable/unstable flag where it sends one


@dataclass
class TensionStats:
    """Counters a tension backend keeps for diagnostics."""

    frames: int = 0
    malformed: int = 0
    checksum_failures: int = 0
    timeouts: int = 0
    reconnects: int = 0
    rejected: int = 0   # frames that parsed but were not published (wrong layout, a jump)


class TensionSensor(abc.ABC):
    """One or more load-cell channels."""

    @abc.abstractmethod
    def open(self) -> None:
        """Open the port(s) (raises PortLostError)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Close the port(s); safe to call twice."""

    @property
    @abc.abstractmethod
    def channels(self) -> list[str]:
        """Channel (cable) names this sensor provides."""

    @abc.abstractmethod
    def poll(self, timeout_s: float) -> list[TensionReading]:
        """Readings completed within ``timeout_s`` (possibly none). Never raises on garbage."""

    @property
    @abc.abstractmethod
    def stats(self) -> TensionStats:
        """Frame, error and reconnect counters."""

    def tare(self, channels: list[str] | None = None) -> None:  # noqa: B027
        """Zero the given channels at their present reading."""


@dataclass
class ServoPlantState:
    """What a servo's shaft physically does, as an emulator or simulated bus reports it."""

    position_rad: float
    velocity_rad_s: float = 0.0
    load_fraction: float = 0.0      # signed fraction of max torque the motor delivers
    temperature_c: float = 40.0
    voltage_v: float = 12.0


class ServoPlant(abc.ABC):
    """The physics behind a servo: the Dynamixel emulator and the simulated bus ask it.

    The standalone emulator uses a simple finite-speed plant; the simulated rig's world
    implements this so the servo pulls a cable on the simulated manipulator.
    """

    @abc.abstractmethod
    def update(self, servo_id: int, goal_rad: float, torque_on: bool,
               now_s: float) -> ServoPlantState:
        """Advance servo ``servo_id`` to time ``now_s`` (monotonic) and return its state."""

    def set_speed_limit(self, servo_id: int, speed_rad_s: float | None) -> None:  # noqa: B027
        """The servo's own speed limit toward its goal [rad/s] (None: none below its physical
        top speed), as its Moving Speed / Profile Velocity register sets it."""


class TensionSource(abc.ABC):
    """The physics behind a load cell: what the emulated display or simulated sensor reads."""

    @abc.abstractmethod
    def tension_n(self, channel: str, now_s: float) -> float:
        """True cable tension [N] of ``channel`` at time ``now_s`` (monotonic), before noise."""

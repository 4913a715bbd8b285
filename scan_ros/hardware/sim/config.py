"""Parameters of the simulated rig (the ``sim`` section of config/sim_rig.yaml)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scan_ros.config import config_path, load_section, setting

SECTION = 'sim'


@dataclass
class SimRigConfig:
    """The simulated bench: servos, spools, cables, load cells and the manipulator's truth.

    Cables are listed in the order of ``scan_ros.names.CABLE_NAMES`` (a, b); servo i pulls
    cable i. Defaults follow the paper's bench where it gives a figure (MX-28R servo,
    0.1 mm stainless cable) and are estimates otherwise (spool radius, cable length).
    """

    servo_ids: list = setting([1, 2], 'Dynamixel ids of the servos pulling cables a and b')
    spool_radius_m: float = setting(0.01, 'radius of the spool on each servo shaft [m]',
                                    low=1e-4, high=0.1)
    servo_max_speed_rad_s: float = setting(
        5.76, 'top shaft speed of a servo (MX-28 no-load 55 rpm at 12 V) [rad/s]',
        low=0.01, high=100.0)
    servo_position_gain_per_s: float = setting(
        80.0, "bandwidth of the servo's position loop near its goal [1/s]", low=0.1, high=1e4)
    servo_initial_rad: list = setting([0.0, 0.0], 'shaft angle of each servo at start [rad]')
    servo_stall_torque_nm: float = setting(2.5, 'stall torque (load fraction = torque / it)',
                                           low=0.01, high=100.0)
    supply_voltage_v: float = setting(12.0, 'voltage the servos report [V]', low=0.0, high=30.0)
    temperature_c: float = setting(38.0, 'temperature the servos report [degC]',
                                   low=-20.0, high=120.0)
    cable_slack_m: list = setting(
        [0.0, 0.0], 'cable a/b pulled onto the spool before it is taut (shaft at 0 rad) [m]')
    cable_stiffness_n_per_m: float = setting(
        3000.0, 'axial stiffness of one cable from spool to tip anchor (EA/L) [N/m]',
        low=10.0, high=1e7)
    tension_noise_n: float = setting(0.005, 'standard deviation of load-cell noise [N]',
                                     low=0.0, high=10.0)
    tension_offset_n: list = setting([0.0, 0.0], 'zero offset of load cell a/b (before tare) [N]')
    noise_seed: int = setting(0, 'seed of the load-cell noise generator', low=0, high=2**31 - 1)
    model_file: str = setting('', "manipulator YAML of the world's truth; empty = shipped file")
    youngs_modulus_pa: float = setting(
        0.0, "true Young's modulus; 0 = the model file's (nominal) value [Pa]",
        low=0.0, high=3e11)
    friction_coefficient: float = setting(
        -1.0, 'true routing-knot friction coefficient; < 0 = the model file value',
        low=-1.0, high=1.0)
    tip_force_n: list = setting([0.0, 0.0, 0.0],
                                'initial external tip force (the XYZ stage) in scan_base [N]')
    solve_tolerance_m: float = setting(
        1e-7, 'cable-length residual at which a tension solve has converged [m]',
        low=1e-12, high=1e-3)
    resolve_threshold_m: float = setting(
        5e-8, 'cable displacement change below which the tensions are not re-solved [m]',
        low=0.0, high=1e-3)
    reversal_threshold_m: float = setting(
        1e-7, 'cable travel against its last direction that counts as a reversal [m]',
        low=0.0, high=1e-3)
    display_rate_hz: float = setting(
        50.0, 'samples per second of each simulated load-cell display', low=0.1, high=5000.0)


def load_sim_config(path: str | Path | None = None) -> SimRigConfig:
    """The ``sim`` section of ``path`` (default: config/sim_rig.yaml; defaults if absent)."""
    if path is None:
        path = config_path('sim_rig.yaml')
        if not Path(path).exists():
            return SimRigConfig()
    return load_section(SimRigConfig, path, SECTION)

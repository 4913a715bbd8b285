"""The experiments as lists of steps: the paper's free bending and stiffness (Section III),
and ``tip_targets`` (commanding the shape through shape_controller_node).

Pure logic, no rclpy. A :class:`Step` says what the rig must hold during it (the tension
setpoint of each cable, the lateral tip force) and how the model should treat it
(``sliding``: +1 while the cable is being pulled, -1 while it is released). A tip_targets
step holds a bending-angle goal instead (``extra``: ``goal_rad``, ``feedback``, ``kind``
'target' or 'sinusoid', ``phase``), run by :mod:`scan_ros.experiments.tip_targets`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from scan_ros import names
from scan_ros.config import ConfigError, setting

FREE_BENDING = 'free_bending'
STIFFNESS = 'stiffness'
TIP_TARGETS = 'tip_targets'
PROTOCOLS = (FREE_BENDING, STIFFNESS, TIP_TARGETS)


@dataclass
class ProtocolConfig:
    """What the experiment does; every field is an experiment_node parameter."""

    protocol: str = setting(FREE_BENDING, 'which experiment to run', choices=PROTOCOLS)
    bending_cable: str = setting(names.CABLE_NAMES[0], 'the cable that is pulled',
                                 choices=names.CABLE_NAMES)
    # free bending (paper: 0 -> 4 N by 0.5 N and back, three times)
    tension_start_n: float = setting(0.0, 'first (and last) tension of a cycle [N]',
                                     low=0.0, high=10.0)
    tension_max_n: float = setting(4.0, 'highest tension of a cycle [N]', low=0.0, high=10.0)
    tension_step_n: float = setting(0.5, 'tension increment between steps [N]',
                                    low=0.01, high=10.0)
    cycles: int = setting(3, 'loading/unloading cycles', low=1, high=100)
    # stiffness (paper: 0.1 to 0.4 N by 0.05 N, without and with cable tension)
    force_start_n: float = setting(0.1, 'smallest lateral tip force [N]', low=0.0, high=2.0)
    force_max_n: float = setting(0.4, 'largest lateral tip force [N]', low=0.0, high=2.0)
    force_step_n: float = setting(0.05, 'lateral force increment [N]', low=0.001, high=2.0)
    force_direction: float = setting(1.0, 'sign of the lateral force along scan_base x',
                                     low=-1.0, high=1.0)
    stiffness_tensions_n: list = setting(
        [0.0, 2.0], 'cable tension held during each lateral-force series [N]')
    # tip targets: bending-angle goals both ways across the workspace, then a sinusoid
    target_max_rad: float = setting(
        2.618, 'tip_targets: largest bending-angle goal, each way (150 deg) [rad]',
        low=0.0, high=4.0)
    target_step_rad: float = setting(
        0.5236, 'tip_targets: step between goals (30 deg) [rad]', low=0.01, high=4.0)
    target_sides: str = setting(
        'both', "tip_targets: goals on 'both' sides of straight, or on the 'positive' (+x, "
        'cable a) side only (on a mirror-symmetric simulated rig the -x side repeats it)',
        choices=('both', 'positive'))
    open_loop: bool = setting(
        True, 'tip_targets: also run the goals feedforward only (first), for comparison; '
        'the estimator learns meanwhile, the closed loop starts with its estimate')
    sinusoid_amplitude_rad: float = setting(
        1.5708, 'tip_targets: amplitude of the sinusoidal bending goal (90 deg); 0 = none '
        '[rad]', low=0.0, high=4.0)
    sinusoid_frequency_hz: float = setting(
        0.05, 'tip_targets: frequency of the sinusoidal goal [Hz]', low=0.001, high=5.0)
    sinusoid_periods: float = setting(
        1.0, 'tip_targets: periods of the sinusoid (it starts at -amplitude, at rest)',
        low=0.1, high=100.0)
    sinusoid_rate_hz: float = setting(
        20.0, 'tip_targets: bending goals sent per second during the sinusoid',
        low=1.0, high=500.0)
    target_band_m: float = setting(
        1e-4, "tip_targets: a goal's settle time ends when the tip comes within this of the "
        'goal and stays [m]', low=1e-6, high=0.01)

    def check(self) -> None:
        """Cross-field checks the per-field ranges cannot express (raises ConfigError)."""
        if self.tension_max_n < self.tension_start_n:
            raise ConfigError(f'tension_max_n ({self.tension_max_n}) is below tension_start_n '
                              f'({self.tension_start_n})')
        if self.force_max_n < self.force_start_n:
            raise ConfigError(f'force_max_n ({self.force_max_n}) is below force_start_n '
                              f'({self.force_start_n})')
        if self.force_direction not in (-1.0, 1.0):
            raise ConfigError(f'force_direction must be 1 or -1, got {self.force_direction}')
        if any(t < 0 or t > 10 for t in self.stiffness_tensions_n):
            raise ConfigError('stiffness_tensions_n: tensions must lie in 0 - 10 N, got '
                              f'{self.stiffness_tensions_n}')
        if self.protocol == TIP_TARGETS and self.target_step_rad > self.target_max_rad > 0:
            raise ConfigError(f'target_step_rad ({self.target_step_rad}) is above '
                              f'target_max_rad ({self.target_max_rad})')


@dataclass
class Step:
    """One held condition of an experiment, recorded once it has settled."""

    index: int                        # 0-based position in the protocol
    protocol: str
    label: str                        # e.g. 'c1_load_2.50N', 'T2.00N_F0.150N'
    tensions_n: dict[str, float]      # setpoint of every cable [N]
    tip_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)  # in scan_base [N]
    cycle: int = 0                    # free bending: 1-based cycle; stiffness: series
    direction: str = 'load'           # 'load' (tension rising) or 'unload'
    sliding: int = 1                  # +1 pulled, -1 released (the model's friction sign)
    prompt: str = ''                  # what the bench operator must do (stiffness)
    extra: dict = field(default_factory=dict)

    @property
    def lateral_force_n(self) -> float:
        return float(self.tip_force_n[0])


def levels(start: float, stop: float, step: float) -> list[float]:
    """start, start+step, ... up to stop inclusive (robust to float steps)."""
    if step <= 0:
        raise ConfigError(f'step must be positive, got {step}')
    count = int(math.floor((stop - start) / step + 1e-9))
    out = [round(start + k * step, 9) for k in range(count + 1)]
    if stop - out[-1] > 1e-9:
        out.append(round(stop, 9))
    return out


def _tensions(cfg: ProtocolConfig, value: float) -> dict[str, float]:
    return {c: (value if c == cfg.bending_cable else 0.0) for c in names.CABLE_NAMES}


def free_bending_steps(cfg: ProtocolConfig) -> list[Step]:
    """0 -> max -> 0 by ``tension_step_n``, ``cycles`` times; shared end/start points once."""
    cfg.check()
    up = levels(cfg.tension_start_n, cfg.tension_max_n, cfg.tension_step_n)
    down = list(reversed(up[:-1]))
    steps: list[Step] = []
    for cycle in range(1, cfg.cycles + 1):
        rising = up if cycle == 1 else up[1:]
        for value, direction in [(v, 'load') for v in rising] + [(v, 'unload') for v in down]:
            steps.append(Step(
                index=len(steps), protocol=FREE_BENDING,
                label=f'c{cycle}_{direction}_{value:.2f}N', tensions_n=_tensions(cfg, value),
                cycle=cycle, direction=direction, sliding=1 if direction == 'load' else -1))
    return steps


def stiffness_steps(cfg: ProtocolConfig) -> list[Step]:
    """For each held tension: a zero-force reference, then each lateral force in turn."""
    cfg.check()
    forces = [0.0] + [f for f in levels(cfg.force_start_n, cfg.force_max_n, cfg.force_step_n)
                      if f > 0.0]
    steps: list[Step] = []
    for series, tension in enumerate(cfg.stiffness_tensions_n, start=1):
        for force in forces:
            fx = cfg.force_direction * force
            if force == 0.0:
                prompt = (f'Series {series}: remove any load from the tip (0 N lateral force); '
                          f'cable tension {tension:.2f} N.')
            else:
                side = '+x' if fx > 0 else '-x'
                prompt = (f'Series {series}: set the XYZ stage so the tip carries {force:.3f} N '
                          f'lateral force toward {side} (cable tension {tension:.2f} N).')
            steps.append(Step(
                index=len(steps), protocol=STIFFNESS, label=f'T{tension:.2f}N_F{force:.3f}N',
                tensions_n=_tensions(cfg, tension), tip_force_n=(fx, 0.0, 0.0), cycle=series,
                direction='load', sliding=1, prompt=prompt))
    return steps


def target_angles(cfg: ProtocolConfig) -> list[float]:
    """0 -> +max -> -max -> 0 by ``target_step_rad``: every goal is reached once pulling
    away from straight and once releasing toward it, on both sides (``target_sides``
    'positive': 0 -> +max -> 0) [rad]."""
    up = levels(0.0, cfg.target_max_rad, cfg.target_step_rad) if cfg.target_max_rad > 0 \
        else [0.0]
    if cfg.target_sides == 'positive':
        return up + up[-2::-1]
    down = [-a for a in up[1:]]
    return up + up[-2::-1] + down + down[-2::-1] + [0.0]


def tip_targets_steps(cfg: ProtocolConfig) -> list[Step]:
    """The goals feedforward only (``open_loop``), the same goals closed loop, then the
    sinusoid (a closed-loop goal at -amplitude first, where it starts at rest). The run
    starts from the nominal model (``extra['reset']`` on its first step); feedforward only,
    the controller's estimator learns E and the friction from the tracked tip without the
    feedforward using them, and the closed loop starts with what it learnt."""
    cfg.check()
    steps: list[Step] = []

    def add(label: str, **extra) -> None:
        steps.append(Step(index=len(steps), protocol=TIP_TARGETS, label=label, tensions_n={},
                          cycle=len({s.extra['phase'] for s in steps} | {extra['phase']}),
                          extra=extra))

    phases = ([('open_loop', False)] if cfg.open_loop else []) + [('closed_loop', True)]
    for phase, feedback in phases:
        for angle in target_angles(cfg):
            add(f'{phase.split("_")[0]}_{math.degrees(angle):+04.0f}deg', goal_rad=angle,
                feedback=feedback, kind='target', phase=phase, reset=not steps)
    amplitude = cfg.sinusoid_amplitude_rad
    if amplitude > 0:
        add(f'sine_start_{-math.degrees(amplitude):+04.0f}deg', goal_rad=-amplitude,
            feedback=True, kind='target', phase='sinusoid_start', reset=False)
        add(f'sine_{math.degrees(amplitude):.0f}deg_{cfg.sinusoid_frequency_hz:g}Hz',
            goal_rad=-amplitude, feedback=True, kind='sinusoid', phase='sinusoid',
            reset=False, amplitude_rad=amplitude, frequency_hz=cfg.sinusoid_frequency_hz,
            periods=cfg.sinusoid_periods, rate_hz=cfg.sinusoid_rate_hz)
    return steps


def build_steps(cfg: ProtocolConfig) -> list[Step]:
    if cfg.protocol == FREE_BENDING:
        return free_bending_steps(cfg)
    if cfg.protocol == STIFFNESS:
        return stiffness_steps(cfg)
    if cfg.protocol == TIP_TARGETS:
        return tip_targets_steps(cfg)
    raise ConfigError(f'protocol {cfg.protocol!r} is not one of {", ".join(PROTOCOLS)}')

"""Settings of the experiment node: how it runs a protocol (the protocol and the settle
criteria are :class:`ProtocolConfig` and :class:`SettleConfig`). No rclpy here."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

from scan_ros.config import ConfigError, from_mapping, read_yaml, setting
from scan_ros.experiments.protocols import ProtocolConfig
from scan_ros.experiments.runner import SettleConfig

RIG_KINDS = ('sim', 'bench')
NODE_NAME = 'experiment_node'


@dataclass
class ExperimentConfig:
    """How the experiment node runs a protocol."""

    rig: str = setting('sim', 'sim: the node applies tip forces through sim/tip_wrench; '
                       'bench: it prompts the operator and waits for experiment/confirm',
                       choices=RIG_KINDS, read_only=True)
    output_dir: str = setting('', 'folder for run folders; empty = $SCAN_RUNS_DIR or '
                              './scan_runs')
    run_name: str = setting('', 'name of the next run folder; empty = <UTC time>_<protocol>')
    autostart: bool = setting(False, 'start the protocol once the node is up, '
                              'without waiting for experiment/start')
    ready_timeout_s: float = setting(
        30.0, 'give up a run if tensions, tracked tip, servo states and the servo torque '
        'service are not there within this [s]',
        low=0.5, high=600.0)
    confirm_timeout_s: float = setting(
        0.0, 'bench: fail the run if the operator does not confirm within this; 0 = wait [s]',
        low=0.0, high=86400.0)
    service_timeout_s: float = setting(
        3.0, 'how long to wait for servo/release and servo/enable_torque [s]',
        low=0.1, high=60.0)
    enable_torque: bool = setting(True, 'switch servo torque on (servo/enable_torque) '
                                  'before the first step')
    record: bool = setting(True, 'record every topic of the run (MCAP) besides the step table')
    status_period_s: float = setting(0.25, 'experiment/status and setpoint refresh period [s]',
                                     low=0.02, high=10.0, read_only=True)


SETTINGS_CLASSES = (ExperimentConfig, ProtocolConfig, SettleConfig)


def split_settings(values: dict, source: str = NODE_NAME
                   ) -> tuple[ExperimentConfig, ProtocolConfig, SettleConfig]:
    """One flat parameter mapping -> the three settings objects (unknown keys are errors)."""
    parts: list[dict] = [{} for _ in SETTINGS_CLASSES]
    for key, value in values.items():
        for i, cls in enumerate(SETTINGS_CLASSES):
            if key in {f.name for f in dataclasses.fields(cls)}:
                parts[i][key] = value
                break
        else:
            known = sorted(f.name for cls in SETTINGS_CLASSES for f in dataclasses.fields(cls))
            raise ConfigError(f'{source}: unknown key {key!r} (known: {", ".join(known)})')
    exp, proto, settle = (from_mapping(cls, part, source)
                          for cls, part in zip(SETTINGS_CLASSES, parts, strict=True))
    proto.check()
    return exp, proto, settle


def load_experiment_settings(path: str | os.PathLike, node_name: str = NODE_NAME
                             ) -> tuple[ExperimentConfig, ProtocolConfig, SettleConfig]:
    """The experiment node's section of a ROS parameter file (``/**`` values included)."""
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping of node names')
    known = {f.name for cls in SETTINGS_CLASSES for f in dataclasses.fields(cls)}
    merged: dict = {}
    # '/**' first, then the node's own sections ('experiment_node', '/**/experiment_node',
    # '/scan/experiment_node', ...), which win
    keys = ['/**'] + [k for k in data if isinstance(k, str) and k != '/**'
                      and k.rstrip('/').split('/')[-1] == node_name]
    for key in keys:
        section = data.get(key)
        if not isinstance(section, dict):
            continue
        params = section.get('ros__parameters', {}) or {}
        if key == '/**':
            params = {k: v for k, v in params.items() if k in known}
        merged.update(params)
    return split_settings(merged, f'{path} [{node_name}]')

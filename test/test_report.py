"""Report pieces without ROS: stiffness series, overshoot handling, CLI errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scan_ros.experiments.protocols import ProtocolConfig, build_steps
from scan_ros.experiments.report import ReportError, lateral_series, make_report, model_lateral
from scan_ros.model import ScanModel, load_parameters
from scan_ros.recording import StepLog, write_run_info

ROOT = Path(__file__).resolve().parent.parent


def _stiffness_run(path: Path, params, lost: tuple[int, ...] = ()) -> None:
    """Rows a perfect rig with ``params`` would record for the stiffness protocol; the steps
    ``lost`` (numbers) had no tracked tip (the camera lost it: NaN, as the runner writes)."""
    model = ScanModel(params)
    log = StepLog(path, ['step', 'label'])
    write_run_info(path, {'protocol': 'stiffness', 'protocol_config': {'force_direction': 1.0}})
    for s in build_steps(ProtocolConfig(protocol='stiffness', stiffness_tensions_n=[0.0, 1.0],
                                        force_max_n=0.3, force_step_n=0.1)):
        t = s.tensions_n['cable_a']
        tip = model.solve(t, 0.0, tip_force_n=s.tip_force_n).tip_position_m
        if s.index + 1 in lost:
            tip = np.full(3, np.nan)
        log.append({'step': s.index + 1, 'label': s.label, 'protocol': s.protocol,
                    'cycle': s.cycle, 'direction': s.direction, 'sliding': s.sliding,
                    'settled': True, 'setpoint_cable_a_n': t, 'setpoint_cable_b_n': 0.0,
                    'tension_cable_a_n': t, 'tension_cable_b_n': 0.0,
                    'force_x_n': s.tip_force_n[0], 'tip_x_m': tip[0], 'tip_y_m': 0.0,
                    'tip_z_m': tip[2]})
    log.close()


def test_stiffness_report_measures_what_the_model_predicts(tmp_path):
    params = load_parameters()
    run = tmp_path / 'stiff'
    _stiffness_run(run, params)
    out = make_report([run])
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['stiffness_steps'] == 8 and summary['free_bending_steps'] == 0
    assert 'calibration' not in summary
    lateral = summary['lateral']
    assert set(lateral) == {'0', '1'}
    assert lateral['0']['force_n'] == pytest.approx([0.1, 0.2, 0.3])
    expected = model_lateral(params, 0.0, np.array([0.1, 0.2, 0.3]))
    assert lateral['0']['displacement_m'] == pytest.approx(expected, abs=1e-6)  # solve tol
    assert summary['lateral_stiffness_mm_per_n']['0'] == pytest.approx(
        expected[-1] * 1e3 / 0.3, rel=1e-4)
    for name in summary['plots']:
        assert (out / name).stat().st_size > 0
    assert 'Lateral stiffness' in (out / 'summary.md').read_text()


def test_report_copes_with_steps_the_camera_lost(tmp_path):
    """Steps without a tracked tip are counted and left out, not plotted as zeros or NaN."""
    params = load_parameters()
    run = tmp_path / 'stiff'
    _stiffness_run(run, params, lost=(3, 6))
    out = make_report([run])
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['steps_without_tip'] == 2
    for series in summary['lateral'].values():
        assert all(np.isfinite(series['displacement_m']))
        assert len(series['force_n']) == 2               # one of three forces lost each
    for name in summary['plots']:
        assert (out / name).stat().st_size > 0


def test_lateral_series_needs_a_zero_force_reference():
    rows = [{'_run': 'r', 'cycle': 1, 'force_x_n': 0.1, 'tip_x_m': 0.01, 'tip_z_m': 0.04,
             'setpoint_cable_a_n': 0.0}]
    assert lateral_series(rows) == {}
    rows.insert(0, {'_run': 'r', 'cycle': 1, 'force_x_n': 0.0, 'tip_x_m': 0.0, 'tip_z_m': 0.043,
                    'setpoint_cable_a_n': 0.0})
    [(force, d)] = lateral_series(rows)[0.0]
    # the paper's tip displacement: along the force (x), not the in-plane distance
    assert force == 0.1 and d == pytest.approx(0.01)
    rows[1]['force_x_n'], rows[1]['tip_x_m'] = -0.1, -0.01     # pushed toward -x
    assert lateral_series(rows)[0.0] == [(0.1, pytest.approx(0.01))]


def test_report_errors_are_one_line(tmp_path):
    with pytest.raises(ReportError, match='no such run folder'):
        make_report([tmp_path / 'missing'])
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ReportError, match='not a run folder'):
        make_report([tmp_path / 'empty'])
    out = subprocess.run([sys.executable, '-m', 'scan_ros.cli.scan_report',
                          str(tmp_path / 'missing')], capture_output=True, text=True, cwd=ROOT,
                         timeout=60)
    assert out.returncode == 2 and out.stdout == ''
    assert out.stderr.strip().count('\n') == 0 and 'no such run folder' in out.stderr


def test_exclusions_flag_overshoot_and_stuck_knots():
    from scan_ros.experiments.report import exclusions

    def row(t, x, overshoot=False, run='r'):
        return {'_run': run, 'tension_cable_a_n': t, 'tip_x_m': x, 'tip_z_m': 0.03,
                'overshoot': overshoot}
    rows = [row(3.5, 0.0260), row(4.0, 0.0279), row(3.5, 0.02795), row(3.0, 0.02792),
            row(2.5, 0.0241), row(2.0, 0.0206, overshoot=True), row(2.0, 0.0206, run='other')]
    # after the reversal at 4 N the tip stays put for two steps: stuck; the next one moves
    assert exclusions(rows) == ['', '', 'stuck', 'stuck', '', 'overshoot', '']

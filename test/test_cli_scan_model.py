"""scan_model command line: outputs and one-line errors."""

import json
import math
import subprocess
import sys

import pytest

from scan_ros.model import ScanModel, load_parameters
from scan_ros.model.calibration import paper_protocol, simulate_samples, write_samples_csv


def run(*args, check=True):
    proc = subprocess.run([sys.executable, '-m', 'scan_ros.cli.scan_model', *args],
                          capture_output=True, text=True, timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_predict_json_has_si_keys():
    out = json.loads(run('predict', '--tension', '7.0', '--json').stdout)
    assert set(out) >= {'bending_angle_rad', 'tip_position_m', 'joint_angles_rad',
                        'segment_tensions_n', 'peak_strain'}
    assert abs(math.degrees(out['bending_angle_rad']) - 172) < 10
    assert len(out['joint_angles_rad']) == 19 and len(out['tip_position_m']) == 3
    assert math.isclose(sum(out['joint_angles_rad']), out['bending_angle_rad'], rel_tol=1e-9)


def test_predict_tip_force_and_text_output():
    out = json.loads(run('predict', '--tension', '0', '--tip-force-x', '0.3', '--json').stdout)
    assert 0.020 < out['tip_position_m'][0] < 0.0275
    text = run('predict', '--tension', '2').stdout
    assert 'bending angle' in text and 'peak strain' in text


def test_sweep_csv_and_compare():
    lines = run('sweep', '--stop', '2', '--step', '0.5', '--csv').stdout.strip().splitlines()
    assert lines[0].startswith('tension_a_n,') and len(lines) == 6
    angles = [float(line.split(',')[1]) for line in lines[1:]]
    assert angles == sorted(angles) and angles[0] == 0.0
    cmp = json.loads(run('compare', '--moment', '0.009', '--json').stdout)
    assert cmp['scan']['bending_angle_rad'] > cmp['rectangular']['bending_angle_rad']
    # at the same bending angle SCAN needs less moment and strains less (paper Sec. II-E)
    same = cmp['rectangular_same_angle']
    assert same['tip_moment_nm'] > 0.009 and cmp['moment_saving'] > 0.1
    assert cmp['scan']['peak_strain'] < same['peak_strain']


def test_calibrate_csv(tmp_path):
    params = load_parameters()
    truth = ScanModel(params.replace(youngs_modulus_pa=72e9, friction_coefficient=0.06))
    path = tmp_path / 'data.csv'
    write_samples_csv(path, simulate_samples(truth, paper_protocol(4.0, 1.0, 1), 0.0))
    out = json.loads(run('calibrate', str(path), '--json').stdout)
    assert out['youngs_modulus_pa'] == pytest.approx(72e9, rel=0.01)
    assert out['friction_coefficient'] == pytest.approx(0.06, abs=0.005)


@pytest.mark.parametrize('args, message', [
    (('predict', '--tension', '-1'), '>= 0 N'),
    (('predict', '--tension', 'abc'), 'must be a number'),
    (('predict', '--tension', '300'), 'did not converge'),
    (('calibrate', '/nonexistent.csv'), 'no such file'),
    (('predict', '--params', '/nonexistent.yaml'), 'no such file'),
])
def test_errors_are_one_line(args, message):
    proc = run(*args, check=False)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and 'Traceback' not in proc.stderr


@pytest.mark.parametrize('edit, message', [
    (('beam_length_mm: 1.89', 'beam_length_in: 1.89'), "unit 'in'"),
    (('design: scan', 'design: scan\ncolour: red'), "unknown key 'colour'"),
    (('backbone_height_mm: 1.6', 'backbone_height_mm: 0.0016'), 'wrong unit'),
    (('tilt_deg: 31.9', 'tilt_deg: 60.0'), 'cannot assemble'),
])
def test_bad_params_file(tmp_path, edit, message):
    from scan_ros.config import config_path
    text = config_path('scan_manipulator.yaml').read_text()
    assert edit[0] in text
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text.replace(edit[0], edit[1], 1))
    proc = run('predict', '--params', str(bad), check=False)
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1

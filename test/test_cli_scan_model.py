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
    (('predict', '--tension', '1e6'), 'did not converge'),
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


def one_line_error(proc, code, *fragments):
    """The process failed with ``code`` and exactly one stderr line holding every fragment."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr and 'Warning' not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


# -- results beyond the strain limit (issue 9 item 10) ---------------------------------------
def test_overstrained_prediction_is_flagged_and_exits_4():
    proc = run('predict', '--tension', '30', '--json', check=False)
    one_line_error(proc, 4, 'strain limit', '--allow-overstrain')
    out = json.loads(proc.stdout)                 # still printed, flagged
    assert out['over_strain_limit'] is True and out['strain_limit'] == 0.05
    assert out['peak_strain'] > 0.08
    allowed = run('predict', '--tension', '30', '--json', '--allow-overstrain')
    assert json.loads(allowed.stdout)['over_strain_limit'] is True
    text = run('predict', '--tension', '30', '--allow-overstrain').stdout
    assert 'OVER THE STRAIN LIMIT' in text
    # an absurd axial tip force converges to a nonsense shape (beams stretched to 1.2 m):
    # flagged the same way
    one_line_error(run('predict', '--tip-force-z', '1e5', check=False), 4, 'strain limit')
    normal = json.loads(run('predict', '--tension', '7', '--json').stdout)
    assert normal['over_strain_limit'] is False


def test_sweep_and_compare_flag_overstrain():
    proc = run('sweep', '--stop', '40', '--step', '20', '--csv', check=False)
    one_line_error(proc, 4, 'strain limit')
    rows = [line.split(',') for line in proc.stdout.strip().splitlines()]
    assert rows[0][-1] == 'over_strain_limit'
    assert [r[-1] for r in rows[1:]] == ['0', '1', '1']
    assert run('sweep', '--stop', '40', '--step', '20', '--allow-overstrain').returncode == 0
    big = run('compare', '--moment', '0.05', '--json', check=False)
    one_line_error(big, 4, 'strain limit')
    assert json.loads(big.stdout)['scan']['over_strain_limit'] is True


def test_huge_tension_fails_without_numpy_warnings():
    proc = run('predict', '--tension', '1e308', check=False)
    one_line_error(proc, 3, 'did not converge')
    assert 'RuntimeWarning' not in proc.stderr and proc.stdout == ''


@pytest.mark.parametrize('moment', ['0', '-0.001'])
def test_compare_needs_a_positive_moment(moment):
    one_line_error(run('compare', f'--moment={moment}', check=False), 2, '--moment', '> 0')


# -- unreadable parameter files ---------------------------------------------------------------
def test_params_directory_non_utf8_and_bad_paths_are_one_line(tmp_path):
    one_line_error(run('--params', str(tmp_path), 'predict', check=False), 2, 'is a directory')
    latin = tmp_path / 'latin1.yaml'
    latin.write_bytes('design: scan  # Young\xb4s modulus\n'.encode('latin-1'))
    one_line_error(run('--params', str(latin), 'predict', check=False), 2, 'not UTF-8',
                   '0xb4')
    through_file = latin / 'x.yaml'              # a path through a file: NotADirectoryError
    one_line_error(run('predict', '--params', str(through_file), check=False), 2,
                   'cannot read')


def test_config_reader_turns_every_os_error_into_one_line(tmp_path, monkeypatch):
    import builtins

    from scan_ros.config import ConfigError, read_yaml
    good = tmp_path / 'ok.yaml'
    good.write_text('a: 1\n')
    for error in (PermissionError(13, 'Permission denied'), OSError(5, 'Input/output error'),
                  TimeoutError(110, 'Connection timed out')):
        def failing_open(*args, _error=error, **kwargs):
            raise _error
        monkeypatch.setattr(builtins, 'open', failing_open)
        with pytest.raises(ConfigError) as info:
            read_yaml(good)
        monkeypatch.undo()
        assert len(str(info.value).splitlines()) == 1 and error.strerror in str(info.value)
    with pytest.raises(ConfigError, match='not a usable path'):
        read_yaml('bad\0name.yaml')
    assert read_yaml(good) == {'a': 1}


# -- calibrate CSV mistakes -------------------------------------------------------------------
GOOD_ROWS = '1.0,0.0090,0.0420\n2.0,0.0170,0.0390\n3.0,0.0240,0.0330\n'


@pytest.mark.parametrize('text, fragments', [
    ('tension_a_n,tip_x_m,tip_z_m\n1.0,,0.042\n' + GOOD_ROWS, ('line 2', 'tip_x_m is empty')),
    ('tension_a_n,tip_x_m,tip_z_m\n,0.009,0.042\n' + GOOD_ROWS, ('line 2', 'tension_a_n',
                                                                 'empty')),
    ('tension_a_n,tip_x_m,tip_z_m\n' + GOOD_ROWS + '4.0,0.03\n', ('line 5', '2 cells',
                                                                  'tip_z_m')),
    ('tension_a_n,tip_x_m,tip_z_m\n' + GOOD_ROWS + '4.0,0.03,0.02,7\n', ('line 5',
                                                                         'more cells')),
    ('tension_a_n,tip_x_m,tip_z_m\n1.0,9.0,42.0\n2.0,17.0,39.0\n3.0,24.0,33.0\n',
     ('line 2', 'beyond the manipulator\'s reach', 'metres')),
    ('tension_a_n,tip_x_m,tip_z_m,sliding\n1,0.009,0.042,1\n2,0.017,0.039,0.5\n'
     '3,0.024,0.033,1\n', ('line 3', 'sliding must be +1', '0.5')),
    ('tension_a_n,tip_x_m,tip_z_m,sliding\n1,0.009,0.042,1\n2,0.017,0.039,0\n'
     '3,0.024,0.033,1\n', ('line 3', 'sliding must be +1')),
    ('tension_a_n,bending_angle_rad\n7.0,172\n3.0,80\n', ('line 2', 'radians')),
    ('tension_a_n,tip_x_m,tip_z_m,tip_force_x\n' + GOOD_ROWS.replace('\n', ',0\n'),
     ('unknown column', 'tip_force_x')),
    ('tension_a_n,tip_x_m,tip_z_m\n1.0,abc,0.042\n' + GOOD_ROWS, ('line 2', 'not a number')),
    ('tension_a_n,tip_x_m,tip_z_m\n1.0,nan,0.042\n' + GOOD_ROWS, ('line 2', 'finite')),
    ('tension_a_n\n1.0\n2.0\n', ('nothing measured',)),
    ('tension_a_n,tip_force_x_n,tip_displacement_m\n0,0.3,0.024\n0,0,0.02\n',
     ('line 3', 'needs a lateral tip force')),
    ('tension_a_n,tip_force_x_n,tip_displacement_m\n0,0.3,23.87\n0,0.4,26.61\n',
     ('line 2', 'metres')),
])
def test_calibrate_csv_mistakes_are_one_line(tmp_path, text, fragments):
    path = tmp_path / 'data.csv'
    path.write_text(text)
    one_line_error(run('calibrate', str(path), check=False), 2, *fragments)


def test_calibrate_unreadable_csv_is_one_line(tmp_path):
    one_line_error(run('calibrate', str(tmp_path), check=False), 2, 'is a directory')
    latin = tmp_path / 'latin1.csv'
    latin.write_bytes(b'tension_a_n,tip_x_m,tip_z_m\n1,0.01,0.04 \xb5m\n')
    one_line_error(run('calibrate', str(latin), check=False), 2, 'not UTF-8')


# -- inverse (issue 12 part 1) ------------------------------------------------------------------
INVERSE_KEYS = {'tension_a_n', 'tension_b_n', 'bending_angle_rad', 'tip_position_m',
                'projection_distance_m'}


def same_shape_by_predict(out, *extra):
    pred = json.loads(run('predict', '--tension', repr(out['tension_a_n']), '--tension-b',
                          repr(out['tension_b_n']), '--json', *extra).stdout)
    assert pred['bending_angle_rad'] == pytest.approx(out['bending_angle_rad'], abs=1e-5)
    assert pred['tip_position_m'] == pytest.approx(out['tip_position_m'], abs=1e-7)


@pytest.mark.parametrize('extra', [(), ('--pretension', '0.8'), ('--releasing',)])
def test_inverse_angle_then_predict_gives_the_same_shape(extra):
    out = json.loads(run('inverse', '--angle-deg', '120', '--json', *extra).stdout)
    assert set(out) >= INVERSE_KEYS
    assert math.degrees(out['bending_angle_rad']) == pytest.approx(120.0, abs=1e-3)
    assert out['projection_distance_m'] == 0.0
    if '--pretension' in extra:
        assert out['tension_b_n'] == 0.8
    same_shape_by_predict(out, *[e for e in extra if e == '--releasing'])


def test_inverse_tip_projects_and_predict_agrees():
    out = json.loads(run('inverse', '--tip-m=-0.024,0.031', '--json').stdout)
    assert set(out) >= INVERSE_KEYS and out['tension_a_n'] == 0.0 < out['tension_b_n']
    reached = out['tip_position_m']
    assert out['projection_distance_m'] == pytest.approx(
        math.hypot(reached[0] + 0.024, reached[2] - 0.031), abs=1e-12)
    assert 0 < out['projection_distance_m'] < 0.003
    same_shape_by_predict(out)
    text = run('inverse', '--tip-m', '0.02,0.035').stdout
    assert 'goal distance' in text and 'tension a' in text


@pytest.mark.parametrize('args, fragments', [
    (('--angle-deg', '300'), ('beyond', '10 N tension limit')),
    (('--angle-deg', '100', '--tension-limit', '2'), ('2 N tension limit',)),
    (('--tip-m', '0.01,0.0'), ('beyond', 'tension limit')),
    (('--tip-m', '0.01'), ('X,Z',)),
    (('--angle-deg', '10', '--pretension', '12'), ('pretension',)),
    (('--angle-deg', '10', '--tip-m', '0.01,0.02'), ('not allowed',)),
])
def test_inverse_refusals_are_one_line(args, fragments):
    one_line_error(run('inverse', *args, check=False), 2, *fragments)


def test_calibrate_the_papers_points():
    """Mixed samples: the free-bending angle and the lateral-force displacements."""
    from scan_ros.config import config_path
    data = str(config_path('paper_points.csv'))
    out = json.loads(run('calibrate', data, '--fit', 'modulus,radius', '--json').stdout)
    assert out['fitted'] == ['youngs_modulus', 'cable_radius'] and out['free'] == []
    assert out['friction_coefficient'] == 0.08                       # kept
    angle, low, high = (p for p in out['predicted'])
    assert math.degrees(angle['bending_angle_rad']) == pytest.approx(172.0, abs=0.05)
    assert low['tip_displacement_m'] == pytest.approx(0.02387, rel=0.02)
    assert high['tip_displacement_m'] == pytest.approx(0.02661, rel=0.02)
    assert out['mean_tip_error_m'] is None                           # no tips measured
    text = run('calibrate', data, '--fit', 'modulus,friction,radius').stdout
    assert 'do not determine friction and cable_radius separately' in text
    assert 'tip displacement' in text and 'measured 23.87' in text
    one_line_error(run('calibrate', data, '--fit', 'modulus,stiffness', check=False), 2,
                   '--fit takes')

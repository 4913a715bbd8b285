"""End to end on the simulated rig: a shortened free-bending run through bringup (every
real node in one process), its recording read back topic by topic, calibration recovering
the simulated manipulator's true E and friction from that recording, the report, and
Ctrl-C in the middle of a run of the bringup executable."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from scan_ros import names
from scan_ros.recording import message_definition, read_run_info, read_steps, segment_files

ROOT = Path(__file__).resolve().parent.parent
TRUE_E = 66e9            # the simulated manipulator, 18 % below the nominal 80.2 GPa ...
TRUE_MU = 0.15           # ... and 0.08, so the fit has to move to find them
NS = '/scan/'


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """One free-bending cycle 0 -> 4 -> 0 N by 0.5 N (17 steps) on the simulated rig."""
    from scan_ros.cli.demo import run_demo
    out = tmp_path_factory.mktemp('runs')
    result = run_demo(out, cycles=1, max_tension_n=4.0, step_n=0.5, true_modulus_pa=TRUE_E,
                      true_friction=TRUE_MU, run_name='short', say=lambda _t: None)
    return result


def _decoded(run_dir: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open(run_dir / 'run.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def test_shortened_protocol_runs_end_to_end(run):
    assert run.state == 'finished' and run.steps == 17
    rows = read_steps(run.run_dir)
    assert [r['setpoint_cable_a_n'] for r in rows] == \
        [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 3.5, 3.0, 2.5, 2.0, 1.5, 1.0, 0.5, 0.0]
    assert sum(r['settled'] for r in rows) >= 15
    for r in rows:
        # the servo node's tension controller held the setpoint, the camera tracked the tip
        assert abs(r['tension_cable_a_n'] - r['setpoint_cable_a_n']) < 0.1, r['label']
        assert r['tip_samples'] > 0 and np.isfinite(r['tip_x_m'])
        assert len(r['backbone_m']) > 5 and len(r['model_backbone_m']) == 20
    # the tip bends toward +x as cable a pulls, and comes back
    x = [r['tip_x_m'] for r in rows]
    assert x[8] > 0.02 and abs(x[0]) < 1e-3 and abs(x[-1]) < 1e-3
    assert all(b > a for a, b in zip(x[:8], x[1:9], strict=True))
    info = read_run_info(run.run_dir)
    assert info['simulated_truth']['youngs_modulus_pa'] == TRUE_E
    assert info['simulated_truth']['friction_coefficient'] == TRUE_MU


def test_recording_read_back_topic_by_topic(run):
    topics = _decoded(run.run_dir)
    rows = read_steps(run.run_dir)
    t_first = min(t for msgs in topics.values() for t, _ in msgs)
    t_last = max(t for msgs in topics.values() for t, _ in msgs)
    duration = (t_last - t_first) / 1e9
    assert duration > 5

    def rate(topic):
        return len(topics[NS + topic]) / duration

    # measured streams at their rates, with their content
    tension = [m for _, m in topics[NS + names.TENSION]]
    assert rate(names.TENSION) > 5
    assert set(tension[0].name) == set(names.CABLE_NAMES)
    assert max(max(m.effort) for m in tension) == pytest.approx(4.0, abs=0.8)
    joints = [m for _, m in topics[NS + names.SERVO_STATE]]
    assert rate(names.SERVO_STATE) > 5 and len(joints[0].position) == 2
    cable = [m for _, m in topics[NS + names.CABLE_STATE]]
    assert set(cable[0].name) == set(names.CABLE_NAMES)
    assert max(m.position[0] for m in cable) > 0.001       # cable a pulled in by > 1 mm
    tips = [m for _, m in topics[NS + names.CAMERA_TIP]]
    assert rate(names.CAMERA_TIP) > 2 and tips[0].header.frame_id == names.BASE_FRAME
    assert max(m.point.x for m in tips) == pytest.approx(max(r['tip_x_m'] for r in rows),
                                                         abs=2e-3)
    backbone = [m for _, m in topics[NS + names.CAMERA_BACKBONE]]
    assert len(backbone[-1].poses) > 5
    model_tip = [m for _, m in topics[NS + names.MODEL_TIP]]
    assert model_tip and model_tip[0].header.frame_id == names.BASE_FRAME
    assert len(topics[NS + names.MODEL_PATH][-1][1].poses) == 20
    assert NS + names.MODEL_MARKERS in topics and NS + names.MODEL_JOINT_ANGLES in topics
    # the experiment's own outputs
    setpoints = [m.effort[0] for _, m in topics[NS + names.TENSION_SETPOINT]]
    assert max(setpoints) == pytest.approx(4.0) and setpoints[-1] == 0.0
    status = [json.loads(m.data) for _, m in topics[NS + names.EXPERIMENT_STATUS]]
    assert {s['step'] for s in status if s['state'] == 'running'} == set(range(1, 18))
    assert all(s['steps'] == 17 for s in status if s['state'] == 'running')
    wrench = [m for _, m in topics[NS + names.SIM_TIP_WRENCH]]
    assert wrench and all(m.wrench.force.x == 0.0 for m in wrench)
    # every node reported on /diagnostics
    reporters = {st.name.split(':')[0] for _, m in topics['/diagnostics'] for st in m.status}
    assert {'tension_node', 'servo_node', 'camera_node', 'model_node', 'experiment_node',
            'sim_rig_node'} <= reporters
    # rosbag2 conventions: schemas, encodings, offered QoS of each publisher
    with open(run.run_dir / 'run.mcap', 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
        assert schema.data.decode() == message_definition(schema.name)
        qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        expected = 'best_effort' if channel.topic in (
            NS + names.TENSION, NS + names.SERVO_STATE, NS + names.CAMERA_TIP) else None
        if expected:
            assert {q['reliability'] for q in qos} == {expected}, channel.topic
    assert {q['reliability'] for q in yaml.safe_load(next(
        c for c in summary.channels.values()
        if c.topic == NS + names.TENSION_SETPOINT).metadata['offered_qos_profiles'])} == \
        {'reliable'}
    # one finished segment per step between 'prepare' and 'safe_stop'
    segs = [p.name for p in segment_files(run.run_dir)]
    assert segs[0].endswith('_prepare.mcap') and segs[-1].endswith('_safe_stop.mcap')
    assert len(segs) == 17 + 2


def test_calibration_recovers_the_simulated_rigs_true_parameters(run):
    cal = run.summary['calibration']
    assert cal['success']
    assert cal['youngs_modulus_pa'] == pytest.approx(TRUE_E, rel=0.05), cal
    assert cal['friction_coefficient'] == pytest.approx(TRUE_MU, abs=0.03), (
        cal, read_steps(run.run_dir))
    tip = run.summary['tip_error']
    # the fitted model predicts the (well-behaved) steps far better than the nominal one
    assert tip['fitted_steps_mean_mm'] < 0.3
    assert tip['starting_parameters_mean_mm'] > 3 * tip['fitted_steps_mean_mm']


def test_report_files_present_and_non_empty(run):
    from scan_ros.experiments.report import PLOTS
    report = run.report_dir
    assert report == run.run_dir / 'report'
    for name in (*PLOTS, 'summary.md', 'summary.json'):
        path = report / name
        assert path.is_file() and path.stat().st_size > 0, name
    for name in PLOTS:
        assert (report / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    text = (report / 'summary.md').read_text()
    assert '0.41 ± 0.24' in text and '% of the flexible length' in text
    summary = json.loads((report / 'summary.json').read_text())
    assert summary['tip_error']['length_mm'] == 38.0
    assert summary['tip_error']['mean_percent_of_length'] == pytest.approx(
        summary['tip_error']['mean_mm'] / 38.0 * 100)
    # the CLI reports the same run in one line
    out = subprocess.run([sys.executable, '-m', 'scan_ros.cli.scan_report', str(run.run_dir),
                          '-o', str(run.run_dir / 'report_cli')], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(run.run_dir / 'report_cli')


def test_ctrl_c_mid_run_leaves_the_rig_safe_and_the_recording_readable(tmp_path):
    params = yaml.safe_load((ROOT / 'config' / 'sim_rig.yaml').read_text())
    section = params['/**/experiment_node']['ros__parameters']
    section.update({'output_dir': str(tmp_path), 'run_name': 'interrupted'})
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump(params))
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, '-m', 'scan_ros.nodes.bringup', '--params-file',
                             str(path), '--autostart'], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_dir = tmp_path / 'interrupted'
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and len(read_steps(run_dir)) < 3:
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.1)
        assert len(read_steps(run_dir)) >= 3
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    assert 'rig left safe' in output and 'Traceback' not in output
    # the release and torque-off calls were answered (failures are logged as 'torque off: ...')
    assert 'release cables:' not in output and 'torque off:' not in output
    info = read_run_info(run_dir)
    assert info['state'] == 'aborted' and info['recording'] == 'run.mcap'
    rows = read_steps(run_dir)
    assert 3 <= len(rows) < 49
    topics = _decoded(run_dir)
    # the safe stop is in the recording: setpoints back to 0 after the last step
    setpoints = [m for _, m in topics[NS + names.TENSION_SETPOINT]]
    assert list(setpoints[-1].effort) == [0.0, 0.0]
    assert len(topics[NS + names.TENSION]) > 10
    for seg in segment_files(run_dir):
        with open(seg, 'rb') as f:
            assert make_reader(f).get_summary() is not None

"""End to end: a short free-bending run through ``bringup --processes``, every node its own
OS process on the virtual bench (servo bus and load cells on ptys, camera frames over DDS),
then Ctrl-C: the processes stop in the safe-stop order and the devices go away."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState

from scan_ros import names
from scan_ros.graph import GRAPHS, STOP_ORDER
from scan_ros.model import load_parameters
from scan_ros.model.urdf import joint_names
from scan_ros.recording import read_run_info, read_steps

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent


def _short_protocol(tmp_path: Path) -> Path:
    """The shipped virtual bench file with a 5-step protocol (0 -> 1 N -> 0 by 0.5 N)."""
    params = yaml.safe_load((ROOT / 'config' / 'virtual_bench.yaml').read_text())
    params['/**/experiment_node']['ros__parameters'].update(
        cycles=1, tension_max_n=1.0, tension_step_n=0.5, run_name='e2e',
        settle_timeout_s=20.0)          # a loaded CI machine: this tests the graph, not speed
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump(params))
    return path


def test_free_bending_run_with_every_node_in_its_own_process(tmp_path, ros_context, spin):
    started = time.monotonic()
    params = _short_protocol(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'scan_ros.nodes.bringup', '--processes', '--params-file',
         str(params), '--autostart'], cwd=tmp_path, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    probe = Node('probe', namespace=names.DEFAULT_NAMESPACE, context=ros_context)
    images: list[Image] = []
    states: list[JointState] = []
    probe.create_subscription(Image, names.CAMERA_IMAGE, images.append, qos_profile_sensor_data)
    probe.create_subscription(JointState, names.MODEL_JOINT_STATES, states.append, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    run_dir = tmp_path / 'scan_runs' / 'e2e'

    def finished() -> bool:
        assert proc.poll() is None, ''.join(lines)
        return (run_dir / 'run.json').exists() and read_run_info(run_dir).get('state') in (
            'finished', 'failed', 'aborted')
    try:
        assert spin(executor, finished, 150.0), ''.join(lines)
        spin(executor, lambda: images and states, 10.0)
        run_s = time.monotonic() - started
        # the devices exist while it runs: stable links in the working directory
        links = tmp_path / 'scan_virtual_bench'
        assert {p.name for p in links.iterdir()} >= {'servo_bus', 'cable_a', 'cable_b',
                                                     'camera_calibration.yaml'}
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=90)
    finally:
        executor.shutdown()
        probe.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    output = ''.join(lines)
    print(f'\nbringup --processes: run finished after {run_s:.1f} s, '
          f'all stopped {time.monotonic() - started:.1f} s after start')
    assert code == 0, output
    assert 'Traceback' not in output

    # every node of the table ran as its own OS process
    pids = {}
    for line in lines:
        if line.startswith('bringup: started '):
            name, pid = line.split()[2], int(line.split('pid ')[1].rstrip(')\n'))
            pids[name] = pid
    assert list(pids) == [s.name for s in GRAPHS['virtual_bench']]
    assert len(set(pids.values())) == len(pids) and proc.pid not in pids.values()

    # the protocol ran end to end over DDS, with the real drivers on the emulated devices
    info = read_run_info(run_dir)
    assert info['state'] == 'finished', f'{info}\n{output}'
    rows = read_steps(run_dir)
    assert [r['setpoint_cable_a_n'] for r in rows] == [0.0, 0.5, 1.0, 0.5, 0.0]
    for r in rows:
        assert abs(r['tension_cable_a_n'] - r['setpoint_cable_a_n']) < 0.1, r['label']
        assert r['tip_samples'] > 0, r['label']                  # camera_node tracked it
        assert len(r['model_backbone_m']) == 20
    assert rows[2]['tip_x_m'] > 0.005 and abs(rows[0]['tip_x_m']) < 1e-3
    assert abs(rows[2]['tip_x_m'] - rows[2]['model_tip_x_m']) < 1e-3

    # what went over DDS: the bench's camera frames, the model's URDF joint states
    assert images and images[-1].encoding == 'bgr8' and images[-1].width == 640
    assert states and list(states[-1].name) == joint_names(load_parameters().sections)

    # Ctrl-C: servo_node first (torque off), the virtual bench last, links removed
    stopped = [line.split()[1] for line in lines
               if line.startswith('bringup: ') and ' stopped (exit 0)' in line]
    assert sorted(stopped) == sorted(pids), output
    order = [n for stage in STOP_ORDER for n in stage]
    assert stopped == sorted(stopped, key=order.index), stopped
    assert stopped[0] == 'servo_node' and stopped[-1] == 'sim_rig_node'
    assert "every servo's torque is off" in output
    assert not links.exists() or not any(links.iterdir())


def _bringup(*args: str, cwd: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'scan_ros.nodes.bringup', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


def test_a_node_that_exits_stops_the_whole_graph(tmp_path):
    """servo_node refuses its parameters: no half bench keeps running without it."""
    params = yaml.safe_load((ROOT / 'config' / 'virtual_bench.yaml').read_text())
    params['/**/servo_node']['ros__parameters']['rate_hz'] = 0.0     # below its range
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump(params))
    out = _bringup('--processes', '--params-file', str(path), cwd=tmp_path, timeout=120)
    assert out.returncode == 1, out.stdout + out.stderr
    assert 'servo_node exited by itself (code 2): stopping the graph' in out.stdout
    assert '[servo_node] servo_node: error:' in out.stdout and 'rate_hz' in out.stdout
    stopped = {line.split()[1] for line in out.stdout.splitlines()
               if line.startswith('bringup: ') and ' stopped (exit 0)' in line}
    assert stopped == {s.name for s in GRAPHS['virtual_bench']} - {'servo_node'}
    assert 'Traceback' not in out.stdout + out.stderr
    links = tmp_path / 'scan_virtual_bench'
    assert not links.exists() or not any(links.iterdir())


def test_nodes_stopped_while_they_still_import_exit_cleanly(tmp_path, monkeypatch):
    """Ctrl-C right after start reaches every node before its main runs: each one still
    stops with exit code 0 and no traceback (run_node's nodes and experiment_node's own)."""
    from scan_ros.graph import EXPERIMENT_NODE, MODEL_NODE
    from scan_ros.nodes.process_bringup import ProcessGraph
    monkeypatch.chdir(tmp_path)
    lines: list[str] = []
    graph = ProcessGraph((MODEL_NODE, EXPERIMENT_NODE), str(_short_protocol(tmp_path)),
                         names.DEFAULT_NAMESPACE, say=lines.append)
    graph.start()
    clean = graph.stop()
    output = '\n'.join(lines)
    assert clean, output
    assert [(name, code) for name, code, _ in graph.stop_log] == \
        [('experiment_node', 0), ('model_node', 0)], output
    assert 'Traceback' not in output


@pytest.mark.parametrize('args,message', [
    (('--processes', '--params-file', 'config/sim_rig.yaml'), 'rig sim shares one simulated rig'),
    (('--processes', '--params-file', 'missing.yaml'), 'missing.yaml: no such parameter file'),
    (('--params-file', 'config/virtual_bench.yaml'), 'rig virtual_bench runs every node in its'),
])
def test_wrong_rig_for_the_mode_is_a_one_line_error(args, message):
    out = _bringup(*args, cwd=ROOT)
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr

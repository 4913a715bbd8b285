"""Every signal that would end a process takes the safe stop (scan_ros/stop_signals.py):
servo_node on Protocol 1.0 and 2.0, bringup (in one process and with --processes), the
experiment's safe stop, the virtual bench.
The processes run against the Dynamixel emulator in this test process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.recording import read_run_info, read_steps

ROOT = Path(__file__).resolve().parent.parent


def _wait(predicate, timeout_s: float = 30.0, proc: subprocess.Popen | None = None) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return predicate()
        time.sleep(0.05)
    return predicate()


def _popen(args: list[str]) -> subprocess.Popen:
    """Start a scan_ros program with SIGHUP at its default action, as a terminal starts it.

    A suite run under ``nohup`` ignores SIGHUP, a child would inherit that, and by design
    (test_sighup_ignored_at_start_stays_ignored) it would then keep ignoring the SIGHUP
    these tests send: they would wait for an exit that never comes."""
    previous = signal.signal(signal.SIGHUP, signal.SIG_DFL)
    try:
        return subprocess.Popen([sys.executable, '-m', *args], cwd=ROOT, env=dict(os.environ),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGHUP, previous)


def _finish(proc: subprocess.Popen, timeout_s: float = 30.0) -> tuple[int, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out + err


def _signal_when(proc: subprocess.Popen, ready, signum: int,
                 timeout_s: float = 30.0) -> tuple[int, str]:
    """Send ``signum`` once ``ready()``; returns (exit code, stdout + stderr)."""
    try:
        assert _wait(ready, timeout_s, proc), _finish(proc)[1]
        proc.send_signal(signum)
        return _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _kill_leftovers(marker: str) -> list[int]:
    """SIGKILL the processes whose command line names ``marker`` (this test's parameter
    file): nodes a bringup left behind when it died without stopping them."""
    killed = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as f:
                cmdline = f.read().decode(errors='replace')
        except OSError:
            continue
        if marker in cmdline:
            try:
                os.kill(int(entry), signal.SIGKILL)
                killed.append(int(entry))
            except OSError:
                pass
    return killed


def _torque_on(emu: DynamixelEmulator) -> bool:
    return emu.read(1, 'torque_enable') == 1 and emu.read(2, 'torque_enable') == 1


def _torque_off(emu: DynamixelEmulator) -> bool:
    return emu.read(1, 'torque_enable') == 0 and emu.read(2, 'torque_enable') == 0


@pytest.mark.parametrize('protocol, name', [
    ('1.0', 'SIGHUP'), ('2.0', 'SIGHUP'), ('1.0', 'SIGTERM'), ('2.0', 'SIGQUIT'),
    ('1.0', 'SIGUSR1')])
def test_servo_node_turns_torque_off_on_every_stop_signal(tmp_path, protocol, name):
    link = str(tmp_path / 'usb-FTDI_U2D2')
    params = tmp_path / 'servo_node.yaml'
    params.write_text(yaml.safe_dump({'/**/servo_node': {'ros__parameters': {
        'port': link, 'protocol': float(protocol), 'torque_on_start': True,
        'rate_hz': 100.0, 'bus_watchdog_s': 1.0}}}))
    with DynamixelEmulator(protocol, (1, 2), link_path=link, return_delay_s=0.0) as emu:
        proc = _popen(['scan_ros.nodes.servo_node', '--ros-args', '--params-file', str(params)])
        code, output = _signal_when(proc, lambda: _torque_on(emu), getattr(signal, name))
        assert code == 0, output
        assert _torque_off(emu)
    assert 'Traceback' not in output
    if name != 'SIGTERM':
        assert f'servo_node: {name}: shutting down safely' in output


def test_bringup_on_hardware_turns_torque_off_on_sighup(tmp_path):
    link = str(tmp_path / 'usb-FTDI_U2D2')
    params = tmp_path / 'rig.yaml'
    params.write_text(yaml.safe_dump({
        'bringup': {'ros__parameters': {'rig': 'hardware', 'nodes': ['servo_node']}},
        '/**/servo_node': {'ros__parameters': {'port': link, 'torque_on_start': True,
                                               'rate_hz': 100.0}}}))
    with DynamixelEmulator('1.0', (1, 2), link_path=link, return_delay_s=0.0) as emu:
        proc = _popen(['scan_ros.nodes.bringup', '--params-file', str(params)])
        code, output = _signal_when(proc, lambda: _torque_on(emu), signal.SIGHUP)
        assert code == 0, output
        assert _torque_off(emu), output
    assert 'bringup: SIGHUP: shutting down safely' in output and 'Traceback' not in output


def test_process_bringup_stops_its_graph_on_sighup(tmp_path):
    """``bringup --processes``: the nodes run in sessions of their own, so a closed terminal
    reaches only bringup; it must stop them (servo_node first: torque off)."""
    link = str(tmp_path / 'usb-FTDI_U2D2')
    params = tmp_path / 'rig.yaml'
    params.write_text(yaml.safe_dump({
        'bringup': {'ros__parameters': {'rig': 'hardware', 'nodes': ['servo_node']}},
        '/**/servo_node': {'ros__parameters': {'port': link, 'torque_on_start': True,
                                               'rate_hz': 100.0}}}))
    with DynamixelEmulator('1.0', (1, 2), link_path=link, return_delay_s=0.0) as emu:
        proc = _popen(['scan_ros.nodes.bringup', '--processes', '--params-file', str(params)])
        try:
            code, output = _signal_when(proc, lambda: _torque_on(emu), signal.SIGHUP)
            assert code == 0, output
            assert _torque_off(emu)
        finally:
            left = _kill_leftovers(str(params))
    assert not left, f'bringup left node processes running: {left}'
    assert 'servo_node stopped (exit 0)' in output and 'Traceback' not in output, output


@pytest.mark.slow
def test_sighup_mid_run_aborts_the_experiment_and_leaves_the_rig_safe(tmp_path):
    params = yaml.safe_load((ROOT / 'config' / 'sim_rig.yaml').read_text())
    section = params['/**/experiment_node']['ros__parameters']
    section.update({'output_dir': str(tmp_path), 'run_name': 'hangup', 'cycles': 1,
                    'tension_max_n': 2.0, 'tension_step_n': 1.0})
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump(params))
    proc = _popen(['scan_ros.nodes.bringup', '--params-file', str(path), '--autostart'])
    run_dir = tmp_path / 'hangup'
    code, output = _signal_when(proc, lambda: len(read_steps(run_dir)) >= 1, signal.SIGHUP,
                                90.0)
    assert code == 0, output
    assert 'rig left safe' in output and 'Traceback' not in output
    assert read_run_info(run_dir)['state'] in ('aborted', 'finished')


def test_virtual_bench_stops_cleanly_on_sighup(tmp_path):
    links = tmp_path / 'dev'
    proc = _popen(['scan_ros.hardware.sim.virtual_bench', '--link-dir', str(links)])
    try:
        line = proc.stdout.readline()
        assert line, _finish(proc)[1]
        ports = json.loads(line)['ports']
        assert os.path.lexists(ports['servo_bus'])
        proc.send_signal(signal.SIGHUP)
        code, output = _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 0, output
    assert not os.path.lexists(ports['servo_bus'])       # bench.stop() ran: links removed


# -- the mechanism, in this process ---------------------------------------------------------

def test_stop_signals_raise_once_then_let_the_safe_stop_finish():
    from scan_ros.stop_signals import StopSignals
    previous = signal.getsignal(signal.SIGUSR2)
    with StopSignals() as signals:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGUSR2)
            time.sleep(1.0)                       # the handler runs in this thread
        assert signals.received_name == 'SIGUSR2'
        os.kill(os.getpid(), signal.SIGHUP)       # a second one during the safe stop
        time.sleep(0.05)
    assert signal.getsignal(signal.SIGUSR2) == previous


def test_a_signal_while_a_node_is_built_acts_once_it_exists():
    from scan_ros.stop_signals import StopSignals
    built = []
    with StopSignals() as signals:
        with pytest.raises(KeyboardInterrupt):
            with signals.deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.2)
                built.append('node')               # construction is not interrupted
        assert built == ['node']


def test_sighup_ignored_at_start_stays_ignored():
    from scan_ros.stop_signals import StopSignals
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)     # as nohup starts a process
    try:
        with StopSignals():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) != signal.SIG_DFL
    finally:
        signal.signal(signal.SIGHUP, previous)


def test_a_signal_held_back_at_start_acts_once_the_handlers_are_in():
    """bringup --processes starts its nodes with the stop signals blocked: one sent while a
    node still imports waits for its StopSignals, then stops it before anything starts."""
    import threading

    from scan_ros.stop_signals import StopSignals, held_stop_signals
    main = threading.main_thread().ident
    ran = []
    with held_stop_signals():
        signal.pthread_kill(main, signal.SIGTERM)       # pending: blocked in this thread
        time.sleep(0.05)
        with pytest.raises(KeyboardInterrupt):
            with StopSignals():
                ran.append('body')
        assert ran == []
    stops = []
    with held_stop_signals():
        signal.pthread_kill(main, signal.SIGUSR1)
        with StopSignals(on_stop=stops.append) as signals:
            assert stops == [signal.SIGUSR1] and signals.received_name == 'SIGUSR1'
    assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])


def test_a_node_stopped_while_it_imports_exits_cleanly():
    """The race bringup --processes had: SIGINT before the node's main ran."""
    from scan_ros.stop_signals import held_stop_signals
    with held_stop_signals():
        proc = subprocess.Popen([sys.executable, '-m', 'scan_ros.nodes.model_node'],
                                cwd=ROOT, env=dict(os.environ), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
    proc.send_signal(signal.SIGINT)            # long before rclpy is even imported
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, output
    assert 'Traceback' not in output

"""``bringup --processes``: the graph of :mod:`scan_ros.graph` as separate OS processes.

The same nodes, parameters and namespace as the launch files, without the launch system:
each node is ``python -m <module> --ros-args -r __ns:=/<ns> --params-file <file>`` in a
session of its own (a terminal's Ctrl-C reaches only bringup), its output prefixed with
``[<node>]``. Which graph: the parameter file's ``bringup.rig`` (``virtual_bench``: the
virtual bench and the five nodes, ``hardware``: the five nodes). Ctrl-C or SIGTERM stops
the processes stage by stage in the safe-stop order (servo_node first: torque off; the
virtual bench last), each stage waiting for the one before (SIGINT, then SIGTERM, then
SIGKILL after the stage's timeout); so do SIGHUP and every other signal that would end
bringup (:mod:`scan_ros.stop_signals`). A node that exits by itself stops the whole graph the
same way: a half graph (no servo_node, no tension) is not a bench. A node stopped before
its ``main`` runs (still importing) gets the signal once its handlers are in
(:func:`scan_ros.stop_signals.held_stop_signals`), so it too stops with exit code 0. No
rclpy in this process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from scan_ros import graph as node_graph
from scan_ros.config import ConfigError
from scan_ros.stop_signals import StopSignals, held_stop_signals

Say = Callable[[str], None]


def node_command(spec: node_graph.NodeSpec, params_file: str, namespace: str,
                 autostart: bool = False, ros_args: list[str] | None = None) -> list[str]:
    """The command line of one node (the launch files pass the same)."""
    args = [sys.executable, '-m', spec.module, '--ros-args', '-r', f'__ns:=/{namespace}',
            '--params-file', params_file]
    if spec.params_file_parameter:
        args += ['-p', f'{spec.params_file_parameter}:={params_file}']
    if autostart and spec.name == 'experiment_node':
        args += ['-p', 'autostart:=true']
    return args + list(ros_args or [])


class ProcessGraph:
    """Starts, watches and stops the processes of one graph."""

    def __init__(self, specs: tuple[node_graph.NodeSpec, ...], params_file: str,
                 namespace: str, autostart: bool = False, ros_args: list[str] | None = None,
                 say: Say | None = None) -> None:
        self.specs = specs
        self.params_file = params_file
        self.namespace = namespace
        self.autostart = autostart
        self.ros_args = list(ros_args or [])
        self.procs: dict[str, subprocess.Popen] = {}
        self._pumps: list[threading.Thread] = []
        self._print_lock = threading.Lock()
        self._say = say or self._print
        self.stop_log: list[tuple[str, int | None, float]] = []   # (node, code, seconds)

    def _print(self, line: str) -> None:
        with self._print_lock:
            print(line, flush=True)

    def _pump(self, name: str, stream) -> None:
        for line in stream:
            self._say(f'[{name}] {line.rstrip()}')
        stream.close()

    def start(self) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        for spec in self.specs:
            cmd = node_command(spec, self.params_file, self.namespace, self.autostart,
                               self.ros_args)
            # the node starts with the stop signals blocked: stopped while it still imports,
            # it gets the signal once its StopSignals handlers are in and stops cleanly
            with held_stop_signals():
                proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, text=True, env=env,
                                        start_new_session=True)
            self.procs[spec.name] = proc
            pump = threading.Thread(target=self._pump, args=(spec.name, proc.stdout),
                                    name=f'out-{spec.name}', daemon=True)
            pump.start()
            self._pumps.append(pump)
            self._say(f'bringup: started {spec.name} (pid {proc.pid})')

    def exited(self) -> list[tuple[str, int]]:
        """Nodes that have ended, with their exit codes."""
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None]

    def stop(self) -> bool:
        """Stop every process in the safe-stop order; True if each exited with 0."""
        for stage in node_graph.stop_stages(self.specs):
            running = {s.name: self.procs[s.name] for s in stage
                       if s.name in self.procs and self.procs[s.name].poll() is None}
            if not running:
                continue
            started = time.monotonic()
            for proc in running.values():
                proc.send_signal(signal.SIGINT)
            timeout = max(node_graph.STOP_TIMEOUT_S.get(n, node_graph.DEFAULT_STOP_TIMEOUT_S)
                          for n in running)
            for name, proc in running.items():
                code = _wait(proc, max(0.1, started + timeout - time.monotonic()))
                if code is None:
                    self._say(f'bringup: {name} did not stop within {timeout:.0f} s: SIGTERM')
                    proc.terminate()
                    code = _wait(proc, 5.0)
                if code is None:
                    self._say(f'bringup: {name} still running: SIGKILL')
                    proc.kill()
                    code = _wait(proc, 5.0)
                seconds = time.monotonic() - started
                self.stop_log.append((name, code, seconds))
                self._say(f'bringup: {name} stopped (exit {code}) after {seconds:.1f} s')
        for pump in self._pumps:
            pump.join(timeout=2.0)
        return all(p.returncode == 0 for p in self.procs.values())


def _wait(proc: subprocess.Popen, timeout_s: float) -> int | None:
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def resolve(params_file: str | None) -> tuple[str, tuple[node_graph.NodeSpec, ...]]:
    """The parameter file (absolute) and the graph its ``bringup`` section asks for."""
    from scan_ros.config import config_path
    from scan_ros.nodes.bringup import load_bringup_config

    path = Path(params_file) if params_file else config_path('virtual_bench.yaml')
    if not path.is_file():
        raise ConfigError(f'{path}: no such parameter file')
    cfg = load_bringup_config(path)
    if cfg.rig == 'sim':
        raise ConfigError(f'{path}: rig sim shares one simulated rig inside one process; '
                          'for separate processes use config/virtual_bench.yaml (rig '
                          'virtual_bench) or a hardware file')
    return str(path.resolve()), node_graph.graph(cfg.rig, cfg.nodes)


def run(params_file: str | None, namespace: str, autostart: bool,
        ros_args: list[str]) -> int:
    """``bringup --processes``: start the graph, wait for Ctrl-C/SIGTERM or a node's exit."""
    try:
        path, specs = resolve(params_file)
    except ConfigError as exc:
        print(f'bringup: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()
    # every signal that would end bringup (SIGHUP: the terminal closed...) stops the graph
    # in the safe order first; the nodes run in sessions of their own and would not hear it
    with StopSignals(on_stop=lambda _signum: stop.set()):
        return _run_graph(specs, path, namespace, autostart, ros_args, stop)


def _run_graph(specs: tuple[node_graph.NodeSpec, ...], path: str, namespace: str,
               autostart: bool, ros_args: list[str], stop: threading.Event) -> int:
    processes = ProcessGraph(specs, path, namespace, autostart, ros_args)
    print(f'bringup: {len(specs)} processes, namespace /{namespace}, {path}', flush=True)
    code = 0
    try:
        processes.start()
        while not stop.wait(0.1):
            gone = processes.exited()
            if gone:
                name, exit_code = gone[0]
                print(f'bringup: {name} exited by itself (code {exit_code}): stopping the '
                      'graph', flush=True)
                code = 1
                break
    finally:
        started = time.monotonic()
        clean = processes.stop()
        print(f'bringup: every process stopped in {time.monotonic() - started:.1f} s',
              flush=True)
    return code or (0 if clean else 1)

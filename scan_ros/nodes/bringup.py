"""bringup: every scan_ros node in one process, each node spun by an executor of its own.

    bringup                                   # simulated rig, config/sim_rig.yaml, /scan
    bringup --params-file config/real_rig.yaml --namespace scan2
    bringup --autostart                       # run the configured protocol at once
    bringup --processes [--params-file F]     # every node its own process (virtual bench)

The parameter file's ``bringup`` section says which rig: ``rig: sim`` builds one
:class:`SimulatedRig` (the file's ``sim`` section) that the simulated servo bus, load cells
and camera all share, plus the node that applies ``sim/tip_wrench`` to it; ``rig: hardware``
lets every node open its real device from its own section. Every node reads its section of
the same file. Ctrl-C, SIGTERM, SIGHUP (terminal closed) or any other signal that would end
the process (:mod:`scan_ros.stop_signals`) aborts a run in progress (setpoints 0, cables
released, torque off, recording closed), then each node's own shutdown path runs.

Why an executor per node: rclpy's Python executors rebuild their wait set from every entity
of every node they hold (subscriptions, timers, services, the parameter services, each
publisher's and subscription's QoS event handlers: some 200 in this graph) on every wake,
and every message delivered or timer fired wakes them. One multi-threaded executor for all
the nodes spent half a core on that alone, idle, and handed the camera's frames out late;
each node on a single-threaded executor of its own (its own spin thread) pays only for its
own entities, and a callback runs in the thread that woke for it (a multi-threaded executor
also wakes once more per callback, when its worker hands the entity back). Every node's
callbacks are short and none waits for another's (experiment_node's service calls are made
and waited for in its run's own thread), so no node needs parallel callbacks; ``threads``
> 1 gives experiment_node a multi-threaded executor all the same.

``--processes`` starts the graph of :mod:`scan_ros.graph` (the launch files' table) as
separate OS processes instead (default file config/virtual_bench.yaml, ``rig:
virtual_bench``; see :mod:`scan_ros.nodes.process_bringup`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scan_ros import names
from scan_ros.config import ConfigError, config_path, load_section, setting
from scan_ros.graph import NODE_NAMES as NODES
from scan_ros.stop_signals import StopSignals, say

RIGS = ('sim', 'virtual_bench', 'hardware')
# the node that gets a multi-threaded executor when ``threads`` > 1 (its callback groups
# are reentrant)
MULTI_THREADED_NODE = 'experiment_node'
# a background spin thread wakes this often without work (stopping wakes it at once) [s]
BACKGROUND_POLL_S = 1.0


@dataclass
class BringupConfig:
    """The ``bringup`` section of a rig parameter file."""

    rig: str = setting('sim', 'sim: every device on one simulated rig in this process; '
                       'virtual_bench: the simulated rig behind emulated devices, every node '
                       'its own process (bringup --processes); hardware: each node opens the '
                       'real device of its section', choices=RIGS, read_only=True)
    nodes: list = setting(list(NODES), 'nodes to start (a subset of the default list)')
    threads: int = setting(1, "threads of experiment_node's executor (1: single-threaded, the "
                           'cheapest; every other node has a single-threaded executor of its '
                           'own)', low=1, high=64)


def load_bringup_config(path: str | os.PathLike) -> BringupConfig:
    cfg = load_section(BringupConfig, path, 'bringup')
    _check_nodes(cfg.nodes, f'{path} [bringup]')
    return cfg


def _check_nodes(nodes: list[str], where: str) -> None:
    unknown = [n for n in nodes if n not in NODES]
    if unknown:
        raise ConfigError(f'{where}: unknown node(s) {", ".join(unknown)} '
                          f'(known: {", ".join(NODES)})')


def _overrides(values: dict[str, Any] | None) -> list:
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in (values or {}).items()]


class Bringup:
    """Builds the nodes on one rclpy context; ``spin``/``start`` them, ``shutdown`` at the end.

    ``overrides`` maps a node name to parameter values that win over the file (the demo
    uses it); ``sim_overrides`` changes fields of the simulated rig's configuration.
    """

    def __init__(self, params_file: str | os.PathLike | None = None,
                 namespace: str = names.DEFAULT_NAMESPACE, ros_args: list[str] | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None,
                 sim_overrides: dict[str, Any] | None = None, context: Any = None) -> None:
        import rclpy
        from rclpy.context import Context

        self.params_file = Path(params_file) if params_file else config_path('sim_rig.yaml')
        if not self.params_file.is_file():
            raise ConfigError(f'{self.params_file}: no such parameter file')
        self.config = load_bringup_config(self.params_file)
        if 'nodes' in (overrides or {}).get('bringup', {}):
            self.config.nodes = list(overrides['bringup']['nodes'])
            _check_nodes(self.config.nodes, 'bringup overrides')
        if self.config.rig == 'virtual_bench':
            raise ConfigError(f'{self.params_file}: rig virtual_bench runs every node in its '
                              'own process: bringup --processes (or ros2 launch scan_ros '
                              'scan_sim.launch.py)')
        self.namespace = namespace.strip('/') or names.DEFAULT_NAMESPACE
        self.rig = None
        self.nodes: dict[str, Any] = {}
        self._own_context = context is None
        self.context = context or Context()
        self._overrides = overrides or {}
        self.executors: dict[str, Any] = {}     # node name -> its executor
        self._threads: list[Any] = []          # runner.SpinThread of each, after start()
        self._shut = False
        if self._own_context:
            args = ['--ros-args', '--params-file', str(self.params_file), *(ros_args or [])]
            rclpy.init(args=args, context=self.context,
                       signal_handler_options=_no_signal_handlers())
        try:
            if self.config.rig == 'sim':
                self._make_rig(sim_overrides)
            self._make_nodes()
            self._make_executors()
        except BaseException:
            self.shutdown()
            raise

    # -- construction -------------------------------------------------------------------------
    def _make_rig(self, sim_overrides: dict[str, Any] | None) -> None:
        from dataclasses import replace

        from scan_ros.hardware.sim.config import load_sim_config
        from scan_ros.hardware.sim.world import SimulatedRig, set_shared_rig
        cfg = load_sim_config(self.params_file)
        if sim_overrides:
            cfg = replace(cfg, **sim_overrides)
        self.rig = SimulatedRig(cfg)
        set_shared_rig(self.rig)

    def _kwargs(self, name: str) -> dict[str, Any]:
        kwargs: dict[str, Any] = {'context': self.context, 'namespace': self.namespace}
        if name in self._overrides:
            kwargs['parameter_overrides'] = _overrides(self._overrides[name])
        return kwargs

    def _make_nodes(self) -> None:
        sim = self.rig is not None
        wanted = self.config.nodes
        if 'tension_node' in wanted:
            from scan_ros.nodes.tension_node import TensionNode
            sensor = None
            if sim:
                from scan_ros.hardware.sim.backends import SimTensionSensor
                sensor = SimTensionSensor(rig=self.rig)
            self.nodes['tension_node'] = TensionNode(sensor=sensor, **self._kwargs('tension_node'))
        if 'servo_node' in wanted:
            from scan_ros.nodes.servo_node import ServoNode
            bus = None
            if sim:
                from scan_ros.hardware.sim.backends import SimServoBus
                bus = SimServoBus(rig=self.rig)
            self.nodes['servo_node'] = ServoNode(bus=bus, **self._kwargs('servo_node'))
        if 'camera_node' in wanted:
            from scan_ros.nodes.camera_node import CameraNode
            extra = {'shape_source': self.rig.shape} if sim else {}
            self.nodes['camera_node'] = CameraNode(**extra, **self._kwargs('camera_node'))
        if 'model_node' in wanted:
            from scan_ros.nodes.model_node import ModelNode
            self.nodes['model_node'] = ModelNode(**self._kwargs('model_node'))
        if 'shape_controller_node' in wanted:
            from scan_ros.nodes.shape_controller_node import ShapeControllerNode
            self.nodes['shape_controller_node'] = ShapeControllerNode(
                **self._kwargs('shape_controller_node'))
        if 'experiment_node' in wanted:
            from scan_ros.nodes.experiment_node import ExperimentNode
            node = ExperimentNode(**self._kwargs('experiment_node'))
            node.run_info_extra['params_file'] = str(self.params_file)
            node.run_info_extra['bringup_rig'] = self.config.rig
            if sim:
                truth = self.rig.model.params
                node.run_info_extra['simulated_truth'] = {
                    'youngs_modulus_pa': float(truth.youngs_modulus_pa),
                    'friction_coefficient': float(truth.friction_coefficient),
                    'cable_radius_m': float(truth.cable_radius_m)}
            self.nodes['experiment_node'] = node
        if sim:
            from scan_ros.nodes.sim_rig_node import SimRigNode  # the rig's sim/tip_wrench
            self.nodes['sim_rig_node'] = SimRigNode(self.rig, **self._kwargs('sim_rig_node'))

    def _make_executors(self) -> None:
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
        for name, node in self.nodes.items():
            if name == MULTI_THREADED_NODE and self.config.threads > 1:
                executor = MultiThreadedExecutor(num_threads=self.config.threads,
                                                 context=self.context)
            else:
                executor = SingleThreadedExecutor(context=self.context)
            executor.add_node(node)
            self.executors[name] = executor

    @property
    def experiment(self):
        return self.nodes.get('experiment_node')

    # -- running ------------------------------------------------------------------------------
    def start(self) -> None:
        """Spin every node's executor in a background thread of its own."""
        from scan_ros.nodes.runner import SpinThread
        if self._threads:
            return
        self._threads = [SpinThread(executor, name=f'spin-{name}', poll_s=BACKGROUND_POLL_S)
                         .start() for name, executor in self.executors.items()]

    def spinning(self) -> bool:
        return bool(self._threads) and all(t.is_alive() for t in self._threads)

    def spin(self) -> None:
        """Spin until a stop signal (KeyboardInterrupt), the context shuts down or a callback
        fails (raised here); this thread wakes often, so a signal's handler runs at once."""
        from scan_ros.nodes.runner import SIGNAL_POLL_S
        self.start()
        while self.context.ok() and self.spinning():
            time.sleep(SIGNAL_POLL_S)
        for thread in self._threads:
            if thread.error is not None:
                raise thread.error

    def shutdown(self) -> None:
        """Abort a run, stop spinning, run every node's own safe shutdown (idempotent)."""
        if self._shut:
            return
        self._shut = True
        import rclpy
        exp = self.experiment
        if exp is not None and exp.running:
            if not self.spinning():          # the safe stop's calls need every node served
                self._stop_threads()
                try:
                    self.start()
                except Exception as exc:  # noqa: BLE001 - the context is gone: no calls
                    print(f'bringup: cannot spin for the safe stop: {exc}', file=sys.stderr)
            exp.shutdown(None)
        self._stop_threads()
        from scan_ros.nodes.runner import stop_executor
        for executor in self.executors.values():
            for exc in stop_executor(executor):
                print(f'bringup: a callback failed while stopping: {type(exc).__name__}: '
                      f'{exc}', file=sys.stderr)
        # servo first: torque off straight on the bus, whatever ROS is doing
        for name in ('servo_node', 'shape_controller_node', 'tension_node', 'camera_node',
                     'model_node', 'experiment_node', 'sim_rig_node'):
            node = self.nodes.get(name)
            if node is None:
                continue
            try:
                stop = getattr(node, 'shutdown', None)
                if callable(stop) and name != 'experiment_node':
                    stop()
                node.destroy_node()
            except Exception as exc:  # noqa: BLE001 - keep shutting the others down
                print(f'bringup: {name} shutdown: {exc}', file=sys.stderr)
        if self.rig is not None:
            from scan_ros.hardware.sim.world import set_shared_rig
            set_shared_rig(None)
        if self._own_context:
            rclpy.try_shutdown(context=self.context)


    def _stop_threads(self) -> None:
        for thread in self._threads:
            thread.stop()
        self._threads = []


def _no_signal_handlers():
    from rclpy.signals import SignalHandlerOptions
    return SignalHandlerOptions.NO


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i + 1:]
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.splitlines()[0])
    parser.add_argument('--params-file', help='rig parameter file (default: config/sim_rig.yaml)')
    parser.add_argument('--namespace', default=names.DEFAULT_NAMESPACE,
                        help='namespace of every node (default: scan)')
    parser.add_argument('--autostart', action='store_true',
                        help='start the configured experiment at once')
    parser.add_argument('--processes', action='store_true',
                        help='every node its own process, like the launch files (default '
                             'parameter file: config/virtual_bench.yaml)')
    args = parser.parse_args(argv)
    if args.processes:
        from scan_ros.nodes import process_bringup
        namespace = args.namespace.strip('/') or names.DEFAULT_NAMESPACE
        return process_bringup.run(args.params_file, namespace, args.autostart, ros_args)
    overrides = {'experiment_node': {'autostart': True}} if args.autostart else None
    with StopSignals() as signals:
        return _run(args, ros_args, overrides, signals)


def _run(args: argparse.Namespace, ros_args: list[str], overrides: dict | None,
         signals: StopSignals) -> int:
    from rclpy.exceptions import NameValidationException, ParameterException

    from scan_ros.nodes.runner import report_signal
    bringup = None
    code = 0
    try:
        with signals.deferred():        # the nodes (servo bus thread) must exist to stop them
            bringup = Bringup(args.params_file, args.namespace, ros_args, overrides)
        say(f'bringup: {bringup.config.rig} rig, namespace /{bringup.namespace}, '
            f'nodes: {", ".join(bringup.nodes)}', sys.stdout)
        bringup.spin()
    except KeyboardInterrupt:
        report_signal('bringup', signals)
    except ConfigError as exc:
        say(f'bringup: {exc}')
        code = 2
    except (ParameterException, NameValidationException) as exc:
        say(f'bringup: {str(exc).splitlines()[0]}')
        code = 2
    except Exception as exc:  # noqa: BLE001 - one line, no traceback; safe shutdown below
        say(f'bringup: {type(exc).__name__}: {exc}')
        code = 1
    finally:
        if bringup is not None:
            started = time.monotonic()
            bringup.shutdown()
            say(f'bringup: shut down in {time.monotonic() - started:.1f} s', sys.stdout)
    return code


if __name__ == '__main__':
    sys.exit(main())

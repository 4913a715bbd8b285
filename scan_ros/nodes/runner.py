"""The one ``main()`` every node executable uses: init, spin, always clean up.

A node may define ``shutdown()`` or ``close()`` (stop threads, put the hardware in a safe
state: it must talk to its device directly, since the ROS context may already be gone) and
``exit_message()`` (a fault to report on exit). Errors print one line and set the exit code:
2 for a bad parameter, 1 for a crash; never a traceback.

Every signal that would end the process (Ctrl-C, SIGTERM, SIGHUP when the terminal closes,
SIGQUIT, SIGUSR1/2, ...: :mod:`scan_ros.stop_signals`) takes the same path as Ctrl-C, with
rclpy's own signal handlers off: spinning stops, the node shuts down safely, exit code 0.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from scan_ros.config import ConfigError
from scan_ros.stop_signals import StopSignals, say

# The spinning thread returns to Python at least this often, so a signal's handler runs
# within this time even when no callback is due [s].
SIGNAL_POLL_S = 0.1

YAML_BOOL_HINT = ("type 'BOOL', expecting type 'STRING'",
                  " (YAML reads N, y, off... as booleans: quote the value, e.g. unit: 'N')")


def one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    if YAML_BOOL_HINT[0] in text:
        text += YAML_BOOL_HINT[1]
    return text


def spin(executor: Executor) -> None:
    """Spin until the context or the executor shuts down, like ``executor.spin()`` but
    returning to Python every SIGNAL_POLL_S so a signal's handler (KeyboardInterrupt) runs
    at once. Raises what the callbacks raise."""
    try:
        while executor.context.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
    except ShutdownException:
        pass


class SpinThread:
    """Spins an executor in a background thread until :meth:`stop` (unlike
    ``executor.spin``, it stops without shutting the executor down, so
    :func:`stop_executor` can then wait for the callbacks it handed out)."""

    def __init__(self, executor: Executor, name: str = 'spin',
                 poll_s: float = SIGNAL_POLL_S) -> None:
        self.executor = executor
        self.poll_s = poll_s      # a wait with no work returns this often (stop() wakes it)
        self.error: BaseException | None = None     # what a callback raised: the end
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> SpinThread:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set() and self.executor.context.ok():
                self.executor.spin_once(timeout_sec=self.poll_s)
        except (ShutdownException, ExternalShutdownException):
            pass
        except BaseException as exc:
            self.error = exc
            raise

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Let the current spin_once return and the thread end (no new callbacks start)."""
        self._stop.set()
        self.executor.wake()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)


def stop_executor(executor: Executor, timeout_s: float = 2.0) -> list[BaseException]:
    """Shut down an executor that no thread spins any more, without breaking the callbacks
    it has handed out; returns the exceptions those callbacks raised.

    rclpy up to 7.1.x ``Executor.shutdown`` destroys the executor's guard condition at once
    (its wait for running callbacks is skipped), and a MultiThreadedExecutor's callbacks that
    are still queued for its thread pool are not counted as running at all. A callback that
    starts after that fails on the destroyed guard condition (InvalidHandle), which prints
    "The following exception was never retrieved: cannot use Destroyable ..." when it is
    garbage-collected. So: take the nodes off, wait until every callback handed out has
    finished, collect what they raised, then shut down. Whoever spun it must have stopped
    (:meth:`SpinThread.stop`, or :func:`spin` returned).
    """
    for node in list(executor.get_nodes()):
        executor.remove_node(node)
    deadline = time.monotonic() + timeout_s
    handed_out = list(getattr(executor, '_futures', ()))   # MultiThreadedExecutor's queue
    while not all(task.done() for task in handed_out) and time.monotonic() < deadline:
        time.sleep(0.005)
    tracker = getattr(executor, '_work_tracker', None)
    if tracker is not None:
        tracker.wait(max(0.0, deadline - time.monotonic()))
    failed = [exc for task in handed_out if task.done()
              and (exc := task.exception()) is not None]
    executor.shutdown(timeout_sec=max(0.0, deadline - time.monotonic()))
    return failed


def report_signal(program: str, signals: StopSignals) -> None:
    """One line for a stop by a signal other than Ctrl-C / SIGTERM (they need none)."""
    name = signals.received_name
    if name and name not in ('SIGINT', 'SIGTERM'):
        say(f'{program}: {name}: shutting down safely')


def asks_for_help(args: list[str] | None) -> bool:
    """True if ``-h``/``--help`` is among the arguments before ``--ros-args``."""
    argv = list(sys.argv[1:] if args is None else args)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    return '-h' in argv or '--help' in argv


def node_usage(program: str) -> str:
    """What ``<node> --help`` prints: ROS nodes take their settings as ROS parameters."""
    return (f'usage: {program} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
            '[-r __ns:=/NAMESPACE]]\n'
            f'{program}: a scan_ros node (ros2 run scan_ros {program}). Its parameters, '
            'topics and services are listed in docs/interfaces.md; config/sim_rig.yaml and '
            'config/real_rig.yaml are parameter files for it.')


def report_failure(program: str, exc: Exception, signals: StopSignals) -> int:
    """One line for an error that ended the spin; the exit code (0 if it is a stop signal's
    doing: a signal that lands while rclpy's C++ layer converts a call's arguments comes
    out as that call's TypeError, not as KeyboardInterrupt)."""
    if signals.received_name:
        report_signal(program, signals)
        return 0
    say(f'{program}: error: {type(exc).__name__}: {one_line(exc)}')
    return 1


def run_node(program: str, factory: Callable[..., Node], args: list[str] | None = None,
             context=None) -> int:
    """Build the node with ``factory(context=...)``, spin it, clean up on every exit path."""
    if asks_for_help(args):
        print(node_usage(program))
        return 0
    try:
        with StopSignals() as signals:
            return _run(program, factory, args, context, signals)
    except KeyboardInterrupt:     # a stop held back while the process started: nothing ran
        return 0


def _run(program: str, factory: Callable[..., Node], args: list[str] | None, context,
         signals: StopSignals) -> int:
    node, executor, code = None, None, 0
    try:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
        with signals.deferred():
            node = factory(context=context) if context is not None else factory()
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        report_signal(program, signals)
    except (ConfigError, ParameterException) as exc:
        say(f'{program}: error: {one_line(exc)}')
        code = 2
    except Exception as exc:  # noqa: BLE001 - one line, no traceback; cleanup below
        code = report_failure(program, exc, signals)
    finally:
        if node is not None:
            shutdown = getattr(node, 'shutdown', None) or getattr(node, 'close', None)
            if callable(shutdown):
                shutdown()
            message = getattr(node, 'exit_message', lambda: None)()
            if message:
                say(f'{program}: {message}')
                code = code or 1
            node.destroy_node()
        if executor is not None:
            # Shut it down while the context lives: left to the garbage collector after
            # rclpy's shutdown, Executor.__del__ prints a traceback as the process exits.
            with contextlib.suppress(Exception):
                executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=context)
    return code

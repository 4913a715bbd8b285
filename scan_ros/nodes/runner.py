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


def report_signal(program: str, signals: StopSignals) -> None:
    """One line for a stop by a signal other than Ctrl-C / SIGTERM (they need none)."""
    name = signals.received_name
    if name and name not in ('SIGINT', 'SIGTERM'):
        say(f'{program}: {name}: shutting down safely')


def run_node(program: str, factory: Callable[..., Node], args: list[str] | None = None,
             context=None) -> int:
    """Build the node with ``factory(context=...)``, spin it, clean up on every exit path."""
    try:
        with StopSignals() as signals:
            return _run(program, factory, args, context, signals)
    except KeyboardInterrupt:     # a stop held back while the process started: nothing ran
        return 0


def _run(program: str, factory: Callable[..., Node], args: list[str] | None, context,
         signals: StopSignals) -> int:
    node, code = None, 0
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
        say(f'{program}: error: {type(exc).__name__}: {one_line(exc)}')
        code = 1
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
        rclpy.try_shutdown(context=context)
    return code

"""The one ``main()`` every node executable uses: init, spin, always clean up.

A node may define ``shutdown()`` or ``close()`` (stop threads, put the hardware in a safe
state: it must talk to its device directly, since the ROS context may already be gone) and
``exit_message()`` (a fault to report on exit). Errors print one line and set the exit code:
2 for a bad parameter, 1 for a crash; never a traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from scan_ros.config import ConfigError

YAML_BOOL_HINT = ("type 'BOOL', expecting type 'STRING'",
                  " (YAML reads N, y, off... as booleans: quote the value, e.g. unit: 'N')")


def one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    if YAML_BOOL_HINT[0] in text:
        text += YAML_BOOL_HINT[1]
    return text


def run_node(program: str, factory: Callable[..., Node], args: list[str] | None = None,
             context=None) -> int:
    """Build the node with ``factory(context=...)``, spin it, clean up on every exit path."""
    rclpy.init(args=args, context=context)
    node, code = None, 0
    try:
        node = factory(context=context) if context is not None else factory()
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, ParameterException) as exc:
        print(f'{program}: error: {one_line(exc)}', file=sys.stderr)
        code = 2
    except Exception as exc:  # noqa: BLE001 - one line, no traceback; cleanup below
        print(f'{program}: error: {type(exc).__name__}: {one_line(exc)}', file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            shutdown = getattr(node, 'shutdown', None) or getattr(node, 'close', None)
            if callable(shutdown):
                shutdown()
            message = getattr(node, 'exit_message', lambda: None)()
            if message:
                print(f'{program}: {message}', file=sys.stderr)
                code = code or 1
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return code

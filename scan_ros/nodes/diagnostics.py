"""Publish diagnostic_msgs the way diagnostic_updater does (it has no wheel here)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from scan_ros import names

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE

LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}


def status(name: str, level: bytes, message: str, hardware_id: str = '',
           values: dict[str, Any] | None = None) -> DiagnosticStatus:
    """One DiagnosticStatus; values are formatted with str()."""
    return DiagnosticStatus(
        level=level, name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=k, value=str(v)) for k, v in (values or {}).items()])


class DiagnosticsPublisher:
    """Publishes DiagnosticArray on /diagnostics; statuses are named '<node>: <task>'."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self._pub = node.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)

    def name(self, task: str) -> str:
        return f'{self._node.get_name()}: {task}'

    def publish(self, statuses: Iterable[DiagnosticStatus]) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = list(statuses)
        self._pub.publish(msg)

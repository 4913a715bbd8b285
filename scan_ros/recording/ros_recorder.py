"""Feed a :class:`SegmentedMcapWriter` from raw (serialized) subscriptions of one node.

Like ``ros2 bag record``: topics are discovered from the graph (re-scanned periodically),
each is subscribed with ``raw=True`` (the CDR bytes are written as received, no
re-serialization), the subscription QoS is adapted to what the publishers offer (reliable
only if every publisher is, transient-local only if every publisher is), and the offered
profiles go into the channel metadata.
"""

from __future__ import annotations

import importlib
import re
import threading
from collections.abc import Callable

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from scan_ros.recording.msgdefs import DefinitionError, QosDescription, qos_yaml
from scan_ros.recording.writer import SegmentedMcapWriter

DEFAULT_EXCLUDE = (r'.*/parameter_events$', r'.*/_action/.*', r'.*/_service_event$')


def message_class(type_name: str):
    """Import the Python class of ``pkg/msg/Type`` (raises LookupError with one line)."""
    parts = type_name.split('/')
    if len(parts) != 3:
        raise LookupError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise LookupError(f'message type {type_name} is not installed') from None


def _short(policy) -> str:
    try:
        return policy.short_key
    except AttributeError:
        return str(policy).lower()


def describe_qos(profile: QoSProfile) -> QosDescription:
    """An rclpy QoS profile in rosbag2's recorded form."""
    return QosDescription(
        history=_short(profile.history), depth=int(profile.depth),
        reliability=_short(profile.reliability), durability=_short(profile.durability),
        deadline_ns=int(profile.deadline.nanoseconds),
        lifespan_ns=int(profile.lifespan.nanoseconds),
        liveliness=_short(profile.liveliness),
        liveliness_lease_duration_ns=int(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


class TopicRecorder:
    """Records every matching topic of the ROS graph through ``node`` into ``writer``.

    ``include`` are regular expressions of absolute topic names (default: the node's
    namespace and /diagnostics); ``exclude`` drops matches (parameter events, actions).
    """

    def __init__(self, node: Node, writer: SegmentedMcapWriter, *,
                 include: list[str] | None = None, exclude: list[str] | None = None,
                 rescan_period_s: float = 1.0, depth: int = 100,
                 on_warning: Callable[[str], None] | None = None,
                 callback_group=None) -> None:
        self._node = node
        self._writer = writer
        ns = node.get_namespace().rstrip('/')
        default = [re.escape(ns) + '/.*', r'/diagnostics$', r'/rosout$']
        self._include = [re.compile(p) for p in (include or default)]
        self._exclude = [re.compile(p) for p in (exclude or DEFAULT_EXCLUDE)]
        self._depth = int(depth)
        self._group = callback_group
        self._warn = on_warning or (lambda text: node.get_logger().warning(text))
        self._subs: dict[str, object] = {}
        self._skipped: set[str] = set()
        self._lock = threading.Lock()
        self._stopped = False
        self.counts: dict[str, int] = {}
        self._timer = node.create_timer(rescan_period_s, self.scan,
                                        callback_group=callback_group) \
            if rescan_period_s > 0 else None

    @property
    def topics(self) -> list[str]:
        return sorted(self._subs)

    def _wanted(self, topic: str) -> bool:
        return any(p.match(topic) for p in self._include) and \
            not any(p.match(topic) for p in self._exclude)

    def scan(self) -> list[str]:
        """Subscribe to topics that appeared since the last scan; returns the new ones."""
        new = []
        with self._lock:
            if self._stopped:
                return new
            for topic, types in self._node.get_topic_names_and_types():
                if topic in self._subs or topic in self._skipped or not self._wanted(topic):
                    continue
                if len(types) != 1:
                    self._skipped.add(topic)
                    self._warn(f'recorder: {topic} has {len(types)} types, not recorded')
                    continue
                type_name = types[0]
                try:
                    cls = message_class(type_name)
                    self._writer.definition(type_name)
                except (LookupError, DefinitionError) as exc:
                    self._skipped.add(topic)
                    self._warn(f'recorder: {topic} not recorded: {exc}')
                    continue
                offered = [info.qos_profile for info in
                           self._node.get_publishers_info_by_topic(topic)]
                self._subs[topic] = self._subscribe(topic, type_name, cls, offered)
                new.append(topic)
        return new

    def _subscribe(self, topic: str, type_name: str, cls, offered: list[QoSProfile]):
        reliable = bool(offered) and all(
            p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
        latched = bool(offered) and all(
            p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self._depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        qos_text = qos_yaml([describe_qos(p) for p in offered])
        self.counts.setdefault(topic, 0)

        def callback(data: bytes, info: dict) -> None:
            if self._stopped:
                return
            stamp = info.get('source_timestamp') if isinstance(info, dict) else None
            if self._writer.write(topic, type_name, data, publish_time_ns=stamp,
                                  qos_profiles=qos_text):
                self.counts[topic] = self.counts.get(topic, 0) + 1

        return self._node.create_subscription(cls, topic, callback, qos, raw=True,
                                              callback_group=self._group)

    def stop(self) -> None:
        """Stop recording: no more scans, incoming messages are dropped.

        The subscriptions stay until the node is destroyed: destroying them here, from the
        protocol thread while a multi-threaded executor may be taking a message from one of
        them, races with the executor.
        """
        with self._lock:
            self._stopped = True
            if self._timer is not None:
                self._timer.cancel()

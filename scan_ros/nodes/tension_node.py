"""tension_node: cable tensions from the load cells, in newtons, as they arrive.

Backend by the read-only ``backend`` parameter: ``serial`` builds a
:class:`SerialTensionSensor` from the node's parameters; ``sim`` uses the simulated rig's
sensor, which the process that builds the node injects (``TensionNode(sensor=...)``).
An injected sensor is used whatever ``backend`` says.

The sensor is read on a thread of its own, so the executor stays free for the tare
service, parameters and diagnostics whatever the serial port does.
"""

from __future__ import annotations

import math
import sys
import threading
import time

from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from scan_ros import names
from scan_ros.config import ConfigError
from scan_ros.hardware.interfaces import DeviceError, TensionReading, TensionSensor
from scan_ros.hardware.loadcell.config import TensionNodeConfig
from scan_ros.hardware.loadcell.serial_sensor import SerialTensionSensor
from scan_ros.nodes import diagnostics
from scan_ros.nodes.diagnostics import DiagnosticsPublisher, status
from scan_ros.nodes.parameters import declare_config, validate_changes
from scan_ros.nodes.runner import run_node


class _ChannelTrack:
    """What the node saw of one channel (for diagnostics)."""

    def __init__(self) -> None:
        self.count = 0
        self.counted_at_last_report = 0
        self.last: TensionReading | None = None
        self.last_mono = 0.0


class TensionNode(Node):
    """Publishes ``cable/tension``; serves ``cable/tare``; reports per-channel diagnostics."""

    def __init__(self, sensor: TensionSensor | None = None, *,
                 node_name: str = 'tension_node', namespace: str = names.DEFAULT_NAMESPACE,
                 **kwargs) -> None:
        super().__init__(node_name, namespace=namespace, **kwargs)
        self.cfg = declare_config(self, TensionNodeConfig)
        if sensor is None:
            if self.cfg.backend == 'sim':
                raise ConfigError("backend 'sim' needs the simulated rig's sensor injected "
                                  "in-process (or run the virtual bench with backend serial)")
            sensor = SerialTensionSensor(self.cfg)
        self.sensor = sensor
        self.channel_names = list(sensor.channels)
        self._tracks = {name: _ChannelTrack() for name in self.channel_names}
        self._tracks_lock = threading.Lock()
        self._last_report = time.monotonic()
        self._backend_error = ''
        self._backend_errors = 0
        self._problems: dict[str, str] = {}     # channel -> kind of the problem last logged

        self._pub = self.create_publisher(JointState, names.TENSION, qos_profile_sensor_data)
        self.create_service(Trigger, names.TENSION_TARE, self._on_tare)
        self._diag = DiagnosticsPublisher(self)
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        try:
            self.sensor.open()
        except DeviceError as exc:
            self.get_logger().warning(f'{exc}')
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name='tension-reader',
                                        daemon=True)
        self._thread.start()
        self.get_logger().info(
            f'{type(self.sensor).__name__} ({self.cfg.backend}): '
            f'{", ".join(self.channel_names)}')

    # ---- reading -------------------------------------------------------------------------

    def _read_loop(self) -> None:
        last_log = 0.0
        while not self._stop.is_set():
            try:
                readings = self.sensor.poll(self.cfg.poll_timeout_s)
            except Exception as exc:  # noqa: BLE001 - a backend bug must not stop the node
                self._backend_errors += 1
                self._backend_error = _one_line(exc)
                if time.monotonic() - last_log > 5.0:
                    last_log = time.monotonic()
                    self.get_logger().error(f'tension backend failed: {self._backend_error}')
                self._stop.wait(0.1)
                continue
            if self._backend_error and not self._backend_error.startswith('publish'):
                self._backend_error = ''          # the backend works again
            if readings:
                try:
                    self._publish(readings)
                except Exception as exc:  # noqa: BLE001 - e.g. the context shutting down
                    if self._stop.is_set() or not self.context.ok():
                        return
                    self._backend_error = f'publish failed: {_one_line(exc)}'

    def _publish(self, readings: list[TensionReading]) -> None:
        """One message per arrival time; under a flood only each channel's newest reading."""
        latest: dict[str, TensionReading] = {}
        now = time.monotonic()
        with self._tracks_lock:
            for reading in readings:
                track = self._tracks.get(reading.channel)
                if track is None:
                    continue
                track.count += 1
                track.last = reading
                track.last_mono = now
                latest[reading.channel] = reading
        by_stamp: dict[float, list[TensionReading]] = {}
        for reading in latest.values():
            by_stamp.setdefault(reading.stamp_s, []).append(reading)
        for stamp, group in by_stamp.items():
            msg = JointState()
            sec = math.floor(stamp)
            msg.header.stamp = Time(sec=sec, nanosec=min(999_999_999, int((stamp - sec) * 1e9)))
            msg.name = [r.channel for r in group]
            msg.effort = [float(r.tension_n) for r in group]
            self._pub.publish(msg)

    # ---- services and parameters ---------------------------------------------------------

    def _on_tare(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            self.sensor.tare(None)
        except (DeviceError, ValueError) as exc:
            response.success = False
            response.message = _one_line(exc)
            self.get_logger().warning(f'tare refused: {response.message}')
            return response
        response.success = True
        response.message = f'tared {", ".join(self.channel_names)}'
        self.get_logger().info(response.message)
        return response

    def _check_parameters(self, params: list) -> object:
        result = validate_changes(TensionNodeConfig, params)
        if result.successful:
            for p in params:
                if p.name in ('scale', 'offset_n') and len(p.value) != len(self.channel_names):
                    result.successful = False
                    result.reason = (f'{p.name}: needs one entry per channel '
                                     f'({len(self.channel_names)})')
        return result

    def _apply_parameters(self, params: list) -> None:
        for p in params:
            if p.name in ('scale', 'offset_n'):
                setattr(self.cfg, p.name, [float(v) for v in p.value])
            elif p.name == 'stale_after_s':
                self.cfg.stale_after_s = float(p.value)
        if any(p.name in ('scale', 'offset_n') for p in params):
            setter = getattr(self.sensor, 'set_calibration', None)
            if setter is not None:
                for i, name in enumerate(self.channel_names):
                    setter(name, self.cfg.scale[i], self.cfg.offset_n[i])

    # ---- diagnostics ---------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        dt = max(1e-6, now - self._last_report)
        self._last_report = now
        per_channel = getattr(self.sensor, 'channel_status', None)
        statuses = []
        for name in self.channel_names:
            with self._tracks_lock:
                track = self._tracks[name]
                rate = (track.count - track.counted_at_last_report) / dt
                track.counted_at_last_report = track.count
                last, last_mono = track.last, track.last_mono
            values: dict[str, object] = {'rate_hz': f'{rate:.1f}'}
            if last is not None:
                values['last_n'] = f'{last.tension_n:.4f}'
                values['age_s'] = f'{now - last_mono:.3f}'
                values['stable'] = last.stable
            info = per_channel(name) if per_channel is not None else {}
            values.update(info)
            self._log_problem(name, info)
            level, message = self._channel_level(info, last, now - last_mono, rate)
            statuses.append(status(self._diag.name(name), level, message,
                                   str(info.get('port', name)), values))
        stats = self.sensor.stats
        backend_values = {'backend': self.cfg.backend, 'sensor': type(self.sensor).__name__}
        backend_values.update(vars(stats))
        backend_values['backend_errors'] = self._backend_errors
        backend_values['last_backend_error'] = self._backend_error
        level = diagnostics.ERROR if self._backend_error else diagnostics.OK
        statuses.append(status(self._diag.name('backend'), level,
                               self._backend_error or 'running', self.cfg.backend,
                               backend_values))
        self._diag.publish(statuses)

    def _log_problem(self, channel: str, info: dict) -> None:
        """One console line when a channel's likely problem starts, changes or ends."""
        kind = str(info.get('problem_kind') or '')
        before = self._problems.get(channel, '')
        if kind == before:
            return
        self._problems[channel] = kind
        if kind:
            self.get_logger().error(f'{channel}: {info.get("problem")}')
        elif before:
            self.get_logger().info(f'{channel}: readings arrive again')

    def _channel_level(self, info: dict, last: TensionReading | None, age_s: float,
                       rate: float) -> tuple[bytes, str]:
        if info.get('port_state') == 'lost':
            return diagnostics.ERROR, str(info.get('last_error') or 'port lost')
        if info.get('problem'):
            return diagnostics.ERROR, str(info['problem'])
        if last is None:
            return diagnostics.WARN, 'no reading yet'
        if age_s > self.cfg.stale_after_s:
            return diagnostics.WARN, f'no reading for {age_s:.1f} s'
        if not math.isfinite(last.tension_n):
            return diagnostics.ERROR, 'display reports overload'
        return diagnostics.OK, f'{last.tension_n:.3f} N at {rate:.1f} Hz'

    # ---- shutdown ------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the reader and close the sensor (safe to call twice)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        try:
            self.sensor.close()
        except Exception as exc:  # noqa: BLE001 - closing must not raise during shutdown
            print(f'tension_node: closing the sensor failed: {_one_line(exc)}', file=sys.stderr)

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def main(args: list[str] | None = None) -> int:
    return run_node('tension_node', TensionNode, args)



if __name__ == '__main__':
    sys.exit(main())

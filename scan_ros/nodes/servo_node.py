"""servo_node: the cable servos, with tension control and the bench's safety rules.

The bus runs on its own thread (one goal write + one state read per cycle at ``rate_hz``),
so parameter and service calls keep answering while the servos move. The logic lives in
:class:`scan_ros.control.servo_loop.ServoLoop`; this node only wires it to ROS.

    python -m scan_ros.nodes.servo_node --ros-args --params-file config/real_rig.yaml
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from collections.abc import Callable

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.config import ConfigError, check_value, field_info
from scan_ros.control.servo_loop import ERROR, OK, WARN, Sample, ServoLoop, ServoNodeConfig
from scan_ros.hardware.dynamixel.config import DynamixelConfig
from scan_ros.hardware.interfaces import ServoBus
from scan_ros.nodes import diagnostics
from scan_ros.nodes.parameters import declare_config, validate_changes
from scan_ros.nodes.runner import run_node

_LEVELS = {OK: diagnostics.OK, WARN: diagnostics.WARN, ERROR: diagnostics.ERROR}
_DEFAULT = object()


class _Log:
    """The logging.Logger subset ServoLoop and DynamixelBus use, onto a ROS logger."""

    def __init__(self, ros_logger) -> None:
        self._log = ros_logger

    def _fmt(self, msg: str, args: tuple) -> str:
        return msg % args if args else msg

    def info(self, msg: str, *args) -> None:
        self._log.info(self._fmt(msg, args))

    def warning(self, msg: str, *args) -> None:
        self._log.warning(self._fmt(msg, args))

    def error(self, msg: str, *args) -> None:
        self._log.error(self._fmt(msg, args))


CONTROL_PREFIX = 'tension_control.'


def state_due(now_s: float, published_s: float, config: ServoNodeConfig) -> bool:
    """Is the state (servo/joint_states, cable/displacement) due again? At most
    ``state_rate_hz``, with half a bus cycle of slack so that a rate dividing ``rate_hz``
    is kept (50 Hz at 200 Hz: every 4th cycle). Publishing both every cycle was 400
    messages a second that nothing needs, taking a busy PC's time from the control."""
    period = 1.0 / config.state_rate_hz - 0.5 / config.rate_hz
    return now_s - published_s >= period


def default_controller_factory(node: Node) -> Callable[[], object]:
    """TensionController configured by the node's ``tension_control.*`` parameters."""
    from scan_ros.control.tension_controller import TensionController, TensionControllerConfig
    config = declare_config(node, TensionControllerConfig, prefix=CONTROL_PREFIX)
    return lambda: TensionController(config)


def make_bus(config: ServoNodeConfig, logger) -> ServoBus:
    """The bus the ``backend`` parameter names (sim needs the rig's bus injected)."""
    if config.backend == 'dynamixel':
        from scan_ros.hardware.dynamixel.bus import DynamixelBus
        values = {f.name: getattr(config, f.name) for f in dataclasses.fields(DynamixelConfig)}
        return DynamixelBus(DynamixelConfig(**values), logger=logger,
                            travel_rad=lambda: (config.position_min_rad, config.position_max_rad))
    raise ConfigError("backend 'sim': the simulated rig's servo bus must be passed in "
                      '(run servo_node inside the simulated rig, or use the virtual bench '
                      'with backend dynamixel)')


class ServoNode(Node):
    """ROS front of a :class:`ServoLoop` (topics, services, parameters, diagnostics)."""

    def __init__(self, bus: ServoBus | None = None, controller_factory=_DEFAULT,
                 **kwargs) -> None:
        kwargs.setdefault('namespace', names.DEFAULT_NAMESPACE)
        super().__init__('servo_node', **kwargs)
        self.config = declare_config(self, ServoNodeConfig)
        self.config.check()
        log = _Log(self.get_logger())
        self.bus = bus if bus is not None else make_bus(self.config, log)
        if controller_factory is _DEFAULT:
            controller_factory = default_controller_factory(self)
        self.loop = ServoLoop(self.bus, self.config, list(self.config.servo_names),
                              list(self.config.cable_names), controller_factory, log=log)
        self.failure: str | None = None
        self._stop = threading.Event()
        self._shut = False

        self._joint_pub = self.create_publisher(JointState, names.SERVO_STATE,
                                                qos_profile_sensor_data)
        self._cable_pub = self.create_publisher(JointState, names.CABLE_STATE,
                                                qos_profile_sensor_data)
        self.create_subscription(JointState, names.SERVO_COMMAND, self._on_servo_command, 10)
        self.create_subscription(JointState, names.CABLE_COMMAND, self._on_cable_command, 10)
        self.create_subscription(JointState, names.TENSION_SETPOINT, self._on_setpoint, 10)
        self.create_subscription(JointState, names.TENSION, self._on_tension,
                                 qos_profile_sensor_data)
        self.create_service(SetBool, names.SERVO_TORQUE, self._srv_torque)
        self.create_service(Trigger, names.SERVO_STOP, self._trigger('stop'))
        self.create_service(Trigger, names.SERVO_RELEASE, self._trigger('release'))
        self.create_service(Trigger, names.SERVO_CLEAR_ERROR, self._trigger('clear_error'))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag = diagnostics.DiagnosticsPublisher(self)
        self.create_timer(self.config.diagnostics_period_s, self.publish_diagnostics)

        self.loop.running = True
        self._thread = threading.Thread(target=self._run, name='servo-bus', daemon=True)
        self._thread.start()

    # -- bus thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        loop = self.loop
        try:
            loop.connect()
            next_t = time.monotonic()
            published = -math.inf
            while not self._stop.is_set():
                sample = loop.cycle()
                now = time.monotonic()
                if sample is not None and state_due(now, published, self.config):
                    self._publish(sample)
                    published = now
                next_t += 1.0 / self.config.rate_hz
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_t = time.monotonic()   # overran: no burst of catch-up cycles
        except Exception as exc:  # noqa: BLE001 - any crash must end in torque off
            self.failure = f'servo loop crashed: {type(exc).__name__}: {exc}'
            self.get_logger().fatal(self.failure + '; torque off, shutting down')
            problem = loop.safe_stop()
            if problem:
                self.get_logger().error(problem)
            self.context.try_shutdown()
        finally:
            loop.running = False

    def _publish(self, sample: Sample) -> None:
        stamp = self.get_clock().now().to_msg()
        joints = JointState(name=sample.names, position=sample.position_rad,
                            velocity=sample.velocity_rad_s, effort=sample.effort_nm)
        cables = JointState(name=sample.cables, position=sample.cable_m,
                            velocity=sample.cable_m_s)
        joints.header.stamp = cables.header.stamp = stamp
        try:
            self._joint_pub.publish(joints)
            self._cable_pub.publish(cables)
        except Exception:  # noqa: BLE001 - the context may be shutting down under us
            if self.context.ok():
                raise

    def shutdown(self) -> str | None:
        """Stop the bus thread, torque off straight on the bus, close it (idempotent)."""
        if self._shut:
            return None
        self._shut = True
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        problem = self.loop.safe_stop()
        if problem:
            self.get_logger().error(problem)
        return problem

    def destroy_node(self) -> None:
        self.shutdown()
        super().destroy_node()

    # -- topics and services -------------------------------------------------------------------

    def _named(self, msg: JointState, values, order: list[str]) -> dict[str, float]:
        if msg.name:
            return dict(zip(msg.name, values, strict=False))
        return dict(zip(order, values, strict=False)) if len(values) == len(order) else {}

    def _warn(self, problems: list[str]) -> None:
        for problem in problems:
            self.get_logger().warning(problem, throttle_duration_sec=1.0)

    def _on_servo_command(self, msg: JointState) -> None:
        self._warn(self.loop.command_positions(
            self._named(msg, msg.position, list(self.config.servo_names))))

    def _on_cable_command(self, msg: JointState) -> None:
        self._warn(self.loop.command_cables(
            self._named(msg, msg.position, list(self.config.cable_names))))

    def _on_setpoint(self, msg: JointState) -> None:
        self._warn(self.loop.command_tensions(
            self._named(msg, msg.effort, list(self.config.cable_names))))

    def _on_tension(self, msg: JointState) -> None:
        age_s = 0.0
        stamp = msg.header.stamp
        if stamp.sec or stamp.nanosec:      # unstamped: as old as its arrival
            now_ns = self.get_clock().now().nanoseconds
            age_s = (now_ns - (stamp.sec * 1_000_000_000 + stamp.nanosec)) * 1e-9
        self.loop.tension_measured(self._named(msg, msg.effort, list(self.config.cable_names)),
                                   age_s)

    def _srv_torque(self, request: SetBool.Request, response: SetBool.Response):
        response.success, response.message = self.loop.request('enable_torque', request.data)
        return response

    def _trigger(self, action: str):
        def serve(_request: Trigger.Request, response: Trigger.Response):
            response.success, response.message = self.loop.request(action)
            return response
        return serve

    def exit_message(self) -> str | None:
        """The fault that ended the node, if any (printed by the runner on exit)."""
        return self.failure

    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name.startswith(CONTROL_PREFIX):
                return SetParametersResult(
                    successful=False, reason=f'{p.name} is read at start-up: restart servo_node')
        result = validate_changes(ServoNodeConfig, params)
        if not result.successful:
            return result
        defaults = {f.name: d for f, d in field_info(ServoNodeConfig)}
        changes = {p.name: check_value(ServoNodeConfig, p.name, p.value, defaults[p.name])
                   for p in params if p.name in defaults}
        trial = dataclasses.replace(self.config, **changes)
        try:
            trial.check()
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for name, value in changes.items():
            setattr(self.config, name, value)
        return SetParametersResult(successful=True)

    def publish_diagnostics(self) -> None:
        cfg = self.config
        hw_prefix = f'dynamixel:{cfg.port}' if cfg.backend == 'dynamixel' else 'sim'
        statuses = []
        for ch in self.loop.channels:
            level, message, values = self.loop.servo_report(ch)
            statuses.append(diagnostics.status(
                self._diag.name(f'{ch.name} (id {ch.servo_id})'), _LEVELS[level], message,
                f'{hw_prefix}:{ch.servo_id}', values))
        level, message, values = self.loop.bus_report()
        values.update(backend=cfg.backend, port=cfg.port, protocol=cfg.protocol,
                      baud_rate=cfg.baud_rate)
        statuses.append(diagnostics.status(self._diag.name('bus'), _LEVELS[level], message,
                                           hw_prefix, values))
        self._diag.publish(statuses)


def run(args: list[str] | None = None, *, bus: ServoBus | None = None, context=None,
        controller_factory=_DEFAULT) -> int:
    """Spin servo_node until Ctrl-C, a shutdown request or a crash; torque off in every case.

    Returns the exit code (0 normal, 1 crash or device error, 2 bad configuration).
    """
    def build(**kwargs) -> ServoNode:
        return ServoNode(bus=bus, controller_factory=controller_factory, **kwargs)
    return run_node('servo_node', build, args, context=context)


def main(args: list[str] | None = None) -> int:
    return run(args)


if __name__ == '__main__':
    sys.exit(main())

"""Test helpers for servo_node: an emulated rig, a probe node, a stand-in tension controller.

``ProportionalController`` stands in for scan_ros.control.tension_controller (written by
another helper) with the same interface; it exists only in the tests.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from dynamixel_sdk import port_handler
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator
from scan_ros.hardware.finite_speed_plant import FiniteSpeedPlant
from scan_ros.hardware.interfaces import PortLostError, ServoBus, ServoState
from scan_ros.nodes.servo_node import ServoNode

ROOT = Path(__file__).resolve().parent.parent
SLOW_RAD_S = 1.0     # plant speed for tests that act mid-motion
PATIENT_LATENCY_MS = 50


@pytest.fixture(autouse=True)
def patient_sdk(monkeypatch):
    """dynamixel_sdk waits 2 x LATENCY_TIMER + 2 ms (34 ms) for a status packet. This
    machine is shared: the emulator's thread can be off the CPU that long, which would fail
    a test for a reason it does not test. Modules that import this wait ~100 ms instead."""
    monkeypatch.setattr(port_handler, 'LATENCY_TIMER', PATIENT_LATENCY_MS)


def start_servo_node(params: dict, tmp_path: Path) -> subprocess.Popen:
    """servo_node as its own process (python -m ... --ros-args --params-file)."""
    path = tmp_path / 'servo_node.yaml'
    path.write_text(yaml.safe_dump({'/**/servo_node': {'ros__parameters': params}}))
    return subprocess.Popen(
        [sys.executable, '-m', 'scan_ros.nodes.servo_node', '--ros-args', '--params-file',
         str(path)], cwd=ROOT, env=dict(os.environ), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)


class ProportionalController:
    """goal += gain x (setpoint - tension), limited per cycle (test stand-in only)."""

    def __init__(self, config=None, gain_m_per_n: float = 2e-4, max_step_m: float = 1e-4):
        self.gain, self.max_step = gain_m_per_n, max_step_m
        self.goal_m = 0.0
        self.resets = 0
        self.last_age_s: float | None = None

    def reset(self, position_m: float) -> None:
        self.goal_m = position_m
        self.resets += 1

    def update(self, setpoint_n: float, tension_n: float, position_m: float,
               dt_s: float, tension_age_s: float = 0.0) -> float:
        self.last_age_s = tension_age_s
        step = self.gain * (setpoint_n - tension_n)
        self.goal_m += max(-self.max_step, min(self.max_step, step))
        return self.goal_m


class PlantBus(ServoBus):
    """An in-memory ServoBus on a FiniteSpeedPlant: what backend 'sim' gets injected."""

    def __init__(self, ids=(1, 2), plant: FiniteSpeedPlant | None = None) -> None:
        self.plant = plant or FiniteSpeedPlant()
        self._ids = list(ids)
        self.goals = {i: 0.0 for i in ids}
        self.torque = {i: False for i in ids}
        self.opened = False
        self.fail_after: int | None = None   # read_states raises RuntimeError after N reads
        self.reads = 0
        self.torque_calls: list[bool] = []

    @property
    def servo_ids(self) -> list[int]:
        return list(self._ids)

    def open(self) -> None:
        self.opened = True

    def close(self) -> None:
        self.opened = False

    def set_torque(self, enabled: bool, servo_ids=None) -> None:
        if not self.opened:
            raise PortLostError('plant bus: not open')
        self.torque_calls.append(enabled)
        for i in servo_ids or self._ids:
            self.torque[i] = enabled

    def write_goal_positions(self, goals_rad: dict[int, float]) -> None:
        self.goals.update(goals_rad)

    def read_states(self) -> dict[int, ServoState]:
        self.reads += 1
        if self.fail_after is not None and self.reads > self.fail_after:
            raise RuntimeError('simulated bug in the bus')
        now = time.monotonic()
        out = {}
        for i in self._ids:
            s = self.plant.update(i, self.goals[i], self.torque[i], now)
            out[i] = ServoState(i, s.position_rad, s.velocity_rad_s, s.load_fraction,
                                s.voltage_v, s.temperature_c, torque_enabled=self.torque[i],
                                moving=abs(s.velocity_rad_s) > 0)
        return out


class Rig:
    """servo_node + an emulator (unless a bus is injected) + a probe node, one executor."""

    def __init__(self, context, tmp_path, protocol: str = '1.0',
                 plant: FiniteSpeedPlant | None = None, bus: ServoBus | None = None,
                 controller_factory=ProportionalController,
                 prepare: Callable[[DynamixelEmulator], None] | None = None, **params) -> None:
        self.emu = None
        self.link = str(tmp_path / f'usb-FTDI_emulated_{protocol}')
        if bus is None:
            self.plant = plant or FiniteSpeedPlant()
            self.emu = DynamixelEmulator(protocol, (1, 2), plant=self.plant,
                                         return_delay_s=0.0, link_path=self.link)
            if prepare is not None:       # set the servos up before the node sees them
                prepare(self.emu)
            self.emu.start()
        values = {'port': self.link, 'protocol': float(protocol), 'rate_hz': 100.0,
                  'diagnostics_period_s': 0.2, 'max_consecutive_errors': 10,
                  # this process also runs the probe: on a busy machine its tension feed
                  # can lag well past the bench's 0.25 s (tests of staleness set their own),
                  # its bus thread can stall past the 0.1 s bus watchdog and most cycles can
                  # be late (tests of those set their own)
                  'tension_timeout_s': 1.0, 'bus_watchdog_s': 1.0, 'late_cycle_factor': 50.0,
                  **params}
        self.node = ServoNode(bus=bus, controller_factory=controller_factory, context=context,
                              parameter_overrides=[Parameter(k, value=v)
                                                   for k, v in values.items()])
        self.probe = rclpy.create_node('servo_probe', namespace=names.DEFAULT_NAMESPACE,
                                       context=context)
        self.joints: list[JointState] = []
        self.cables: list[JointState] = []
        self.diagnostics: list[DiagnosticArray] = []
        p = self.probe
        p.create_subscription(JointState, names.SERVO_STATE, self.joints.append,
                              qos_profile_sensor_data)
        p.create_subscription(JointState, names.CABLE_STATE, self.cables.append,
                              qos_profile_sensor_data)
        p.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self.diagnostics.append, 10)
        self._pubs = {t: p.create_publisher(JointState, t, 10) for t in
                      (names.SERVO_COMMAND, names.CABLE_COMMAND, names.TENSION_SETPOINT)}
        self._tension_pub = p.create_publisher(JointState, names.TENSION, qos_profile_sensor_data)
        self.tension: Callable[[], dict[str, float] | None] | None = None
        p.create_timer(0.01, self._feed_tension)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(p)

    # -- driving -------------------------------------------------------------------------------

    def _feed_tension(self) -> None:
        if self.tension is None:
            return
        values = self.tension()
        if values:
            msg = JointState(name=list(values), effort=list(values.values()))
            msg.header.stamp = self.probe.get_clock().now().to_msg()
            self._tension_pub.publish(msg)

    def spring_tension(self, n_per_rad: float, override: dict | None = None) -> None:
        """Feed tension = k x max(0, shaft angle) per cable from the latest joint state."""
        def tensions():
            if not self.joints:
                return None
            pos = self.joints[-1].position
            out = {c: n_per_rad * max(0.0, pos[i]) for i, c in enumerate(names.CABLE_NAMES)}
            out.update(override or {})
            return out
        self.tension = tensions

    def constant_tension(self, value_n: float) -> None:
        self.tension = lambda: {c: value_n for c in names.CABLE_NAMES}

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def publish(self, topic: str, names_: list[str], values: list[float]) -> None:
        msg = JointState(name=names_)
        if topic == names.TENSION_SETPOINT:
            msg.effort = values
        else:
            msg.position = values
        self._pubs[topic].publish(msg)

    def call(self, service: str, request=None, timeout_s: float = 5.0):
        srv_type = SetBool if service == names.SERVO_TORQUE else Trigger
        client = self.probe.create_client(srv_type, service)
        assert self.spin_until(client.service_is_ready, timeout_s), f'{service} not ready'
        future = client.call_async(request if request is not None else srv_type.Request())
        assert self.spin_until(future.done, timeout_s), f'{service}: no response'
        self.probe.destroy_client(client)
        return future.result()

    def torque(self, on: bool = True):
        response = self.call(names.SERVO_TORQUE, SetBool.Request(data=on))
        assert response.success, response.message
        return response

    # -- reading -------------------------------------------------------------------------------

    def position(self, servo: int = 0) -> float:
        return self.joints[-1].position[servo] if self.joints else math.nan

    def status(self, contains: str):
        """The latest diagnostic status whose name contains ``contains``."""
        for array in reversed(self.diagnostics):
            for st in array.status:
                if contains in st.name:
                    return st
        return None

    def wait_status(self, contains: str, level: bytes, timeout_s: float = 5.0):
        """Spin until a status named ``contains`` arrives at ``level``; returns it."""
        n, found = len(self.diagnostics), []

        def seen():
            found.extend(st for array in self.diagnostics[n:] for st in array.status
                         if contains in st.name and st.level == level)
            return bool(found)
        assert self.spin_until(seen, timeout_s), \
            f'no {contains} status at level {level!r}; last: {self.status(contains)}'
        return found[0]

    def close(self) -> None:
        self.node.destroy_node()
        self.probe.destroy_node()
        if self.emu is not None:
            self.emu.stop()

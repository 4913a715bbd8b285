"""The experiment node's link to shape_controller_node and to the simulated rig's truth.

:class:`ShapeLinks` (made once by the experiment node) holds the ``bending/goal``
publisher, the controller's service clients and the newest ``shape_controller/status``
and ``sim/tip``; :class:`ShapeRosRigIO` is the tip_targets runner's
:class:`~scan_ros.experiments.tip_targets.ShapeRigIO` over them.
"""

from __future__ import annotations

import json
import math
import threading
from typing import TYPE_CHECKING, Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool, Trigger

from scan_ros import names
from scan_ros.experiments.tip_targets import ShapeRigIO
from scan_ros.nodes.experiment_io import RosRigIO, now_s, sample_time_s

if TYPE_CHECKING:
    from scan_ros.nodes.experiment_node import ExperimentNode


class ShapeLinks:
    """Publishers, clients and the newest controller status / true tip of one node."""

    def __init__(self, node: ExperimentNode, callback_group=None) -> None:
        self.node = node
        self._lock = threading.Lock()
        self.status: tuple[float, dict[str, Any]] | None = None
        self.truth: tuple[float, np.ndarray, float] | None = None
        self.goal_pub = node.create_publisher(Float64, names.BENDING_GOAL, 10)
        node.create_subscription(String, names.SHAPE_STATUS, self._on_status, 10,
                                 callback_group=callback_group)
        node.create_subscription(PoseStamped, names.SIM_TIP, self._on_truth, 10,
                                 callback_group=callback_group)
        group = node._clients_group
        self.clients = {
            'feedback': node.create_client(SetBool, names.SHAPE_FEEDBACK, callback_group=group),
            'reset': node.create_client(Trigger, names.SHAPE_RESET, callback_group=group),
            'stop': node.create_client(Trigger, names.SHAPE_STOP, callback_group=group)}

    def _on_status(self, msg: String) -> None:
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(status, dict):
            with self._lock:
                self.status = (now_s(), status)

    def _on_truth(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        angle = 2.0 * math.atan2(q.y, q.w)
        with self._lock:
            self.truth = (sample_time_s(msg.header.stamp, now_s()), np.array([p.x, p.y, p.z]),
                          angle)

    def newest(self) -> tuple[tuple[float, dict] | None, tuple | None]:
        with self._lock:
            return self.status, self.truth


class ShapeRosRigIO(RosRigIO, ShapeRigIO):
    """The tip_targets runner's rig: RosRigIO plus the shape controller and the truth."""

    def __init__(self, node: ExperimentNode, run_dir, steps) -> None:
        super().__init__(node, run_dir, steps)
        self.links: ShapeLinks = node.shape_links

    def set_bending_goal(self, angle_rad: float) -> None:
        self.links.goal_pub.publish(Float64(data=float(angle_rad)))

    def controller(self, action: str, value: bool = False) -> bool:
        request = SetBool.Request(data=bool(value)) if action == 'feedback' \
            else Trigger.Request()
        what = f'shape controller {action}' + (f' {value}' if action == 'feedback' else '')
        return self._call(self.links.clients[action], request, what)

    def controller_status(self) -> tuple[float, dict[str, Any]] | None:
        return self.links.newest()[0]

    def true_tip(self) -> tuple[float, np.ndarray, float] | None:
        return self.links.newest()[1]

    def wait_ready(self) -> None:
        super().wait_ready()
        node = self.node
        deadline = now_s() + node.config.ready_timeout_s
        while self.controller_status() is None:
            if now_s() > deadline:
                raise TimeoutError(f'no {names.SHAPE_STATUS} within '
                                   f'{node.config.ready_timeout_s:.0f} s (is '
                                   'shape_controller_node running?)')
            self.wait(0.05)

    def safe_stop(self) -> None:
        if not self._stopped:
            self.controller('stop')           # no more setpoints from the controller
        super().safe_stop()

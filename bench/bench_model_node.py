"""model_node latency: a published ``cable/tension`` sample to the ``model/tip`` it produces.

``model_latency_p50_ms`` / ``model_latency_p95_ms`` (target p95 <= 3 ms): model_node runs
in its own process, as on the bench; this process publishes tension samples at 100 Hz (a
slow 0.5 - 4 N sinusoid on cable a, so every sample is a new warm-started solve) and times
each one until the model/tip stamped with it arrives (both times taken here).

For the ratio in one run, the same stream is also sent to model_node as it was before it
solved on arrival (:class:`TimerModelNode`: the samples only mark the model as pending and a
``max_rate_hz`` timer solves, as the node did until issue 9): ``model_latency_timer_*``.
The two variants alternate, two rounds each, so load on the shared machine hits both;
``model_latency_p95_ratio`` = on-arrival p95 / timer p95. A third variant publishes the tip
without solving (``model_latency_floor_*``): what DDS and the rclpy executors of both
processes cost by themselves, the part of the latency model_node cannot remove.

    python bench/bench_model_node.py          # JSON figures
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

RATE_HZ = 100.0
WARMUP_SAMPLES = 100
SAMPLES = 400           # timed per round
ROUNDS = 2


def _node_class(variant: str):
    from scan_ros.nodes.model_node import ModelNode

    if variant == 'on_arrival':
        return ModelNode
    if variant == 'floor':
        from geometry_msgs.msg import PointStamped

        class EchoModelNode(ModelNode):
            """No solve: the tip message goes out at once (transport and executor floor)."""

            def _request_solve(self) -> None:
                tip = PointStamped()
                tip.header.stamp = self._stamp
                self.pub_tip.publish(tip)

        return EchoModelNode

    class TimerModelNode(ModelNode):
        """model_node before issue 9: a sample marks the model pending, a timer solves."""

        def __init__(self, **kwargs) -> None:
            super().__init__(**kwargs)
            self.create_timer(1.0 / self.config.max_rate_hz, self._solve_pending)

        def _request_solve(self) -> None:
            self._pending = True

    return TimerModelNode


def serve(variant: str, namespace: str) -> int:
    """Child process: run one model_node variant until SIGINT/SIGTERM."""
    from scan_ros.nodes.runner import run_node

    cls = _node_class(variant)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    return run_node('model_node', lambda **kw: cls(namespace=namespace, **kw), [])


def _measure(variant: str, namespace: str) -> tuple[list[float], int]:
    """Latencies [ms] of one round against a fresh child, and samples without a tip."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from scan_ros import names

    log = tempfile.TemporaryFile(mode='w+')          # a pipe could fill and stall the child
    child = subprocess.Popen([sys.executable, __file__, '--serve', variant, namespace],
                             env=dict(os.environ), stdout=subprocess.DEVNULL, stderr=log,
                             text=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = Node('model_latency_probe', namespace=namespace, context=ctx)
    sent: dict[tuple[int, int], float] = {}
    latencies: list[float] = []
    lock = threading.Lock()

    def on_tip(msg: PointStamped) -> None:
        now = time.perf_counter()
        with lock:
            start = sent.pop((msg.header.stamp.sec, msg.header.stamp.nanosec), None)
        if start is not None:
            latencies.append((now - start) * 1e3)

    node.create_subscription(PointStamped, names.MODEL_TIP, on_tip, 50)
    pub = node.create_publisher(JointState, names.TENSION, qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 30.0
        while not (pub.get_subscription_count() and node.count_publishers(names.MODEL_TIP)):
            if time.monotonic() > deadline or child.poll() is not None:
                log.seek(0)
                raise RuntimeError(f'model_node ({variant}) did not come up: '
                                   f'{log.read().strip()[-300:]}')
            time.sleep(0.05)
        time.sleep(0.5)                                   # discovery settles both ways
        period = 1.0 / RATE_HZ
        next_t = time.perf_counter()
        timed = 0
        for i in range(WARMUP_SAMPLES + SAMPLES):
            if i == WARMUP_SAMPLES:
                with lock:
                    latencies.clear()
                    sent.clear()
                timed = 0
            msg = JointState(name=list(names.CABLE_NAMES),
                             effort=[2.25 - 1.75 * math.cos(2 * math.pi * 0.25 * i * period),
                                     0.0])
            stamp_ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
            with lock:
                sent[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.perf_counter()
            pub.publish(msg)
            timed += 1
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
        time.sleep(0.2)                                   # the last tips arrive
        with lock:
            result = list(latencies)
        return result, timed - len(result)
    finally:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        spinner.join(timeout=2.0)
        log.close()


def run() -> dict[str, float]:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    namespace = f'bench_latency_{os.getpid()}'
    pooled: dict[str, list[float]] = {'timer': [], 'on_arrival': [], 'floor': []}
    missing = dict.fromkeys(pooled, 0)
    for _ in range(ROUNDS):
        for variant in pooled:
            values, lost = _measure(variant, namespace)
            pooled[variant] += values
            missing[variant] += lost
    out: dict[str, float] = {}
    for variant, prefix in (('on_arrival', 'model_latency'), ('timer', 'model_latency_timer'),
                            ('floor', 'model_latency_floor')):
        values = np.array(pooled[variant])
        if values.size == 0:
            raise RuntimeError(f'no model/tip arrived from model_node ({variant})')
        out[f'{prefix}_p50_ms'] = float(np.percentile(values, 50))
        out[f'{prefix}_p95_ms'] = float(np.percentile(values, 95))
        out[f'{prefix}_missing'] = float(missing[variant])
    out['model_latency_p95_ratio'] = out['model_latency_p95_ms'] / out['model_latency_timer_p95_ms']
    return out


if __name__ == '__main__':
    if len(sys.argv) == 4 and sys.argv[1] == '--serve':
        sys.exit(serve(sys.argv[2], sys.argv[3]))
    print(json.dumps(run(), indent=2))

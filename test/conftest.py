"""Test harness: ROS traffic stays on loopback, each test gets its own rclpy context."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))



def _claim_domain_id() -> str:
    """A ROS domain no other test run on this machine holds (an flock held for the life of
    this process), so parallel runs never see each other's topics; the node processes the
    tests start inherit it through the environment."""
    import fcntl
    import tempfile
    folder = Path(tempfile.gettempdir())
    start = os.getpid() % 100
    for step in range(100):
        domain = 1 + (start + step) % 100
        handle = open(folder / f'scan_ros_test_domain_{domain}.lock', 'w')   # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _DOMAIN_LOCKS.append(handle)
        return str(domain)
    return str(1 + start)


_DOMAIN_LOCKS: list = []
# Before any DDS participant exists: discovery on this machine only, and a domain of our own
# so parallel test runs on one machine do not see each other's topics.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if 'ROS_DOMAIN_ID' not in os.environ:
    os.environ['ROS_DOMAIN_ID'] = _claim_domain_id()
os.environ.setdefault('MPLBACKEND', 'Agg')


@pytest.fixture
def ros_context():
    """A fresh rclpy context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def spin_until(executor, predicate: Callable[[], bool], timeout_s: float = 5.0,
               step_s: float = 0.01) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step_s)
    return predicate()


@pytest.fixture
def spin():
    """The :func:`spin_until` helper as a fixture."""
    return spin_until


@pytest.fixture
def rig_factory(ros_context, tmp_path):
    """servo_node test rigs (test/servo_testing.py), closed after the test."""
    from servo_testing import Rig

    rigs = []

    def make(**kwargs):
        rigs.append(Rig(ros_context, tmp_path, **kwargs))
        return rigs[-1]
    yield make
    for rig in rigs:
        rig.close()

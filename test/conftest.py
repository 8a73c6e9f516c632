"""
Test set-up: DDS on loopback with a domain of this run's own, and an in-process ROS harness.

The environment is set before anything imports rclpy, so every node a test starts (and
every subprocess it spawns) stays on this machine.
"""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

import pytest  # noqa: E402
from ros_harness import RosHarness  # noqa: E402


@pytest.fixture
def ros():
    """Yield a RosHarness: a private rclpy Context with an executor spinning on a thread."""
    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()

"""Test set-up: DDS on loopback, a ROS domain of this run's own, rclpy initialised once."""
from __future__ import annotations

import os

import pytest

# Before any rclpy import creates a participant: keep discovery on this machine and away from
# other runs (a domain from the pid, unless the caller chose one).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 80))

from ehs_episodes.dds_shm import clean_dead_segments  # noqa: E402 (after the DDS settings)

clean_dead_segments()  # what earlier runs' killed processes left


@pytest.fixture(scope='session')
def ros():
    """rclpy initialised for the session (the graph tests' runner node lives in it)."""
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()

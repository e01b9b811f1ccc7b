"""Test set-up: DDS on loopback, a ROS domain of this run's own, rclpy initialised once."""
from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

import pytest

# Before any rclpy import creates a participant: keep discovery on this machine and away from
# other runs (a domain from the pid, unless the caller chose one).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 80))

SHM = Path('/dev/shm')
_LOCKED = re.compile(r'^fastrtps_([0-9a-f]{16}|port\d{1,5})_el$')


def _clean_zombie_shm() -> int:
    """Remove the Fast DDS shared-memory segments and ports of dead processes (what
    `fastdds shm clean` does): each has an `_el` lock file that its live owner holds locked.

    The fault tests kill processes by the dozen; left alone, their segments pile up in
    /dev/shm from run to run on the same machine.
    """
    removed = 0
    for lock in SHM.glob('fastrtps_*_el'):
        if not _LOCKED.match(lock.name):
            continue
        try:
            with lock.open('ab') as f:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)  # fails while the owner lives
        except OSError:
            continue
        base = lock.name[:-3]
        for name in (base, lock.name, f'sem.{base}_mutex'):
            (SHM / name).unlink(missing_ok=True)
        removed += 1
    return removed


_clean_zombie_shm()


@pytest.fixture(scope='session')
def ros():
    """rclpy initialised for the session (the graph tests' runner node lives in it)."""
    import rclpy
    rclpy.init()
    yield
    rclpy.try_shutdown()

"""Fast DDS shared-memory files of dead processes: find and remove them (``fastdds shm clean``).

Every Fast DDS participant maps segments and port files in /dev/shm, each with an ``_el`` lock
file that its live owner holds locked. A process killed with SIGKILL leaves them behind; the
fault drills kill processes by the dozen, and the leftovers pile up from run to run. The graph
launcher removes those of dead processes when it starts and when it stops. No rclpy.
"""
from __future__ import annotations

import fcntl
import re
from pathlib import Path

SHM = Path('/dev/shm')
_LOCKED = re.compile(r'^fastrtps_([0-9a-f]{16}|port\d{1,5})_el$')


def clean_dead_segments(shm: Path = SHM) -> int:
    """Remove the segments and ports whose owner is gone; returns how many."""
    removed = 0
    for lock in shm.glob('fastrtps_*_el'):
        if not _LOCKED.match(lock.name):
            continue
        try:
            with lock.open('ab') as f:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)  # fails while the owner lives
        except OSError:
            continue
        base = lock.name[:-3]
        for name in (base, lock.name, f'sem.{base}_mutex'):
            (shm / name).unlink(missing_ok=True)
        removed += 1
    return removed

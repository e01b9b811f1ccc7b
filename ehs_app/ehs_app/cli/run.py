"""Start one node as ``ros2 run`` would: ``./ehs run PACKAGE EXECUTABLE``."""
from __future__ import annotations

import argparse
import os
import sys


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    r = sub.add_parser('run', help='start one node: ehs run PACKAGE EXECUTABLE [--ros-args ...]')
    r.add_argument('package')
    r.add_argument('executable')
    r.add_argument('args', nargs=argparse.REMAINDER)
    r.set_defaults(func=cmd_run)


def cmd_run(a: argparse.Namespace) -> int:
    """Start one node the way ``ros2 run`` does, through the ament index."""
    from ehs_episodes.processes import GraphError, executable
    try:
        path = executable(a.package, a.executable)
    except (GraphError, Exception) as exc:  # noqa: BLE001 (PackageNotFoundError too)
        print(f'error: {exc}', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.execv(path, [path, *a.args])
    return 0  # not reached

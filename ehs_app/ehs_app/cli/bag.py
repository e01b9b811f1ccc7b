"""Bags, as ``ros2 bag`` has them: ``./ehs bag info BAG``."""
from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    b = sub.add_parser('bag', help='bag tools (like ros2 bag): info')
    verbs = b.add_subparsers(dest='verb', required=True)
    info = verbs.add_parser('info', help='duration, message counts, types, QoS, cut short or '
                            'not, and the episode it recorded')
    info.add_argument('bag', help='a rosbag2 directory')
    info.set_defaults(func=cmd_info)


def cmd_info(a: argparse.Namespace) -> int:
    """Print what ``ros2 bag info`` prints, and the episode's options."""
    from ehs_episodes.bag_info import bag_info
    from ehs_episodes.bag_io import BagError
    try:
        print(bag_info(a.bag).format())
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    return 0

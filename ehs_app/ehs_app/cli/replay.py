"""Play a bag or a session back on its topics: ``./ehs replay``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ehs_app.cli.common import Interrupted


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    pl = sub.add_parser('replay', help="play a bag back on its topics (like ros2 bag play --clock)")
    pl.add_argument('bag')
    pl.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    pl.add_argument('--topics', help='comma-separated topics to play (default all)')
    pl.add_argument('--start', type=float, default=0.0, help='skip the first S seconds')
    pl.add_argument('--loop', action='store_true', help='play again and again')
    pl.add_argument('--namespace', default='', help='publish under this namespace')
    pl.set_defaults(func=cmd_replay)


def cmd_replay(a: argparse.Namespace) -> int:
    """Publish a bag's messages at the recorded pace (or --rate times it), with clock.

    A session plays as its sequence of episodes, each preceded by its TuningEvaluation on
    ``ehs/tuning/evaluation``.
    """
    from ehs_app.replay import BagPlayer, play_session
    from ehs_episodes.bag_io import BagError
    from ehs_episodes.graph import init_ros

    init_ros()
    path = Path(a.bag)
    topics = a.topics.split(',') if a.topics else None
    if (path / 'settings.json').exists():
        try:
            n = play_session(path, rate=a.rate, topics=topics, namespace=a.namespace,
                             log=lambda m: print(m, flush=True))
        except BagError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        print(f'replayed {n} episodes of {path}')
        return 0
    try:
        player = BagPlayer(path, rate=a.rate, topics=topics, start_s=a.start,
                           namespace=a.namespace)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'replaying {len(player.rows)} messages of {a.bag} on {len(player.pubs)} topics at '
          f'{a.rate:g}x', file=sys.stderr)
    for note in player.notes:
        print(f'  note: {note}', file=sys.stderr)
    try:
        while True:
            stats = player.play()
            late = np.array(stats.lateness_s) * 1e6
            print(f'published {stats.messages} messages in {stats.duration_s:.2f} s; lateness '
                  f'median {np.median(late):.0f} us, p99 {np.percentile(late, 99):.0f} us')
            if not a.loop:
                return 0
    except Interrupted as exc:
        return exc.exit_code
    finally:
        player.destroy_node()  # type: ignore[no-untyped-call]  # (rclpy's Node is untyped)

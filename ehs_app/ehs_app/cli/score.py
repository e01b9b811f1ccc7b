"""Recompute fitness from bags: ``./ehs score``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehs_app.cli.common import format_metrics


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    sc = sub.add_parser('score', help='recompute fitness from a bag or a whole session')
    sc.add_argument('path')
    sc.set_defaults(func=cmd_score)


def cmd_score(a: argparse.Namespace) -> int:
    """Recompute fitness from bags; for a session, check every logged fitness against its bag."""
    from ehs_episodes.bag_io import BagError, read_episode
    from ehs_pso_tuner.session_settings import SETTINGS_FILE

    path = Path(a.path)
    if (path / SETTINGS_FILE).exists():
        from ehs_pso_tuner.session_check import check_session
        c = check_session(path)
        print(f'{path}: {c.evaluations} evaluations, {c.rescored} re-scored from their bags in '
              f'{c.wall_s:.1f} s, {c.without_bag} without a bag, {len(c.problems)} problems'
              + ('' if c.problems else ': the log, the bags and the session bag agree'))
        return 1 if c.problems else 0
    try:
        data = read_episode(path)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'{path}:')
    print(format_metrics(data.metrics()))
    for note in data.notes:
        print(f'  note: {note}')
    return 0

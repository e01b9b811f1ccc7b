"""The paper's experiment under conditions a rig has, and gain transfer: ``./ehs study``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehs_app.cli.common import default_bag, progress_printer


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    s = sub.add_parser('study', help="the paper's PSO across plant, period, noise, derivative "
                       'and episode length, and gain transfer paper <-> rig (docs/fidelity.md)')
    s.add_argument('--iterations', type=int, default=250,
                   help='PSO iterations per session (Table 2: 250; a session per mode and '
                   'condition)')
    s.add_argument('--modes', default='measured,kalman,eso',
                   help='comma-separated state sources, a session each per condition '
                   '(default %(default)s)')
    s.add_argument('--only', help='comma-separated condition numbers (1-based; default all)')
    s.add_argument('--out', help='output directory (default bags/study-...; resumable)')
    s.set_defaults(func=cmd_study)


def cmd_study(a: argparse.Namespace) -> int:
    """Run the study and print where its tables are."""
    from ehs_app.study import CONDITIONS, Condition, study
    from ehs_common.parameters import ParameterError
    from ehs_pso_tuner.session_settings import SessionError
    conditions: tuple[Condition, ...] = CONDITIONS
    if a.only:
        try:
            conditions = tuple(CONDITIONS[int(i) - 1] for i in a.only.split(','))
        except (ValueError, IndexError):
            print(f'error: --only takes numbers 1 to {len(CONDITIONS)}, got {a.only!r}',
                  file=sys.stderr)
            return 2
    out = Path(a.out) if a.out else default_bag('study')
    try:
        path = study(out, iterations=a.iterations, conditions=conditions,
                     modes=tuple(m.strip() for m in a.modes.split(',') if m.strip()),
                     log=lambda m: print(m, flush=True), progress=progress_printer())
    except (SessionError, ParameterError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    print(f'study: {path}')
    return 0

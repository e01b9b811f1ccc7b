"""The paper's experiment: ``./ehs reproduce``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehs_app.cli.common import default_bag, progress_printer
from ehs_app.reproduce import REPRODUCE_PROFILES


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    rr = sub.add_parser('reproduce', help="the paper's experiment: tune both modes, report")
    rr.add_argument('--graph', action='store_true',
                    help='tune over the graph (composed; ~15 min a mode) instead of the twin')
    rr.add_argument('--iterations', type=int, default=250)
    rr.add_argument('--workers', type=int, default=1,
                    help='local Dask worker processes (with --graph, a graph instance in each)')
    rr.add_argument('--profile', choices=list(REPRODUCE_PROFILES), default='paper',
                    help="paper: the paper's model (Table 3 as documented); rig: the rig plant "
                    'under the conditions of docs/fidelity.md closest to the paper\'s findings')
    rr.add_argument('--out', help='output directory (default bags/reproduce-...)')
    rr.add_argument('--docs', help='also copy the reports (figures, no bags) here')
    rr.set_defaults(func=cmd_reproduce)


def cmd_reproduce(a: argparse.Namespace) -> int:
    """The paper's experiment end to end (tune both modes, confirm on the graph, report)."""
    from ehs_app.reproduce import reproduce
    from ehs_pso_tuner.session_settings import SessionError
    out = Path(a.out) if a.out else default_bag('reproduce')
    try:
        path = reproduce(out, graph=a.graph, iterations=a.iterations, workers=a.workers,
                         profile=a.profile,
                         docs=Path(a.docs) if a.docs else None,
                         log=lambda m: print(m, flush=True), progress=progress_printer())
    except SessionError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    print(f'report: {path}')
    return 0

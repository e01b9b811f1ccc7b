"""A session's figures and report: ``./ehs report``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    rp = sub.add_parser('report', help="a session's figures (the paper's Figs 5-10) and report")
    rp.add_argument('session')
    rp.set_defaults(func=cmd_report)


def cmd_report(a: argparse.Namespace) -> int:
    """Write the paper's figures and a Markdown report for a session."""
    from ehs_app.report import ReportError, write_report
    try:
        path = write_report(Path(a.session))
    except ReportError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'report: {path}')
    return 0

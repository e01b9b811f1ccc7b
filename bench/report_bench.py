"""Report generation time for a tuning session (target: a 5 x 250 session).

Run: ./ehs bench report_bench SESSION   (e.g. a session of ./ehs tune, with its bags)
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from ehs_app.report import write_report
from ehs_pso_tuner.session_log import read_log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('session')
    a = ap.parse_args()
    session = Path(a.session)
    t0 = time.perf_counter()
    path = write_report(session)
    wall = time.perf_counter() - t0
    print(f'report of {session} ({len(read_log(session))} evaluations): {wall:.1f} s -> {path}')


if __name__ == '__main__':
    main()

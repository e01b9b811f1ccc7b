"""The project's command line (``./ehs ...``): episodes, tuning sessions, bags and reports.

One module per command, each with ``add_parser`` (its arguments) and its ``cmd_*`` function;
what they share is in :mod:`.common`.

Exit codes: 0 success, 1 the episode failed (a node fell silent, the plant faulted), 2 bad
usage or a refused setting.
"""
from __future__ import annotations

import argparse
import signal
import sys

from ehs_app.cli import (
    bag,
    commission,
    episode,
    excite,
    identify,
    params,
    reestimate,
    replay,
    report,
    reproduce,
    rig,
    ros,
    run,
    score,
    study,
    tune,
    up,
    view,
)
from ehs_app.cli.common import Interrupted, raise_interrupted
from ehs_common.parameters import ParameterError
from ehs_identification.errors import IdentificationError

__all__ = ['Interrupted', 'build_parser', 'main']

COMMANDS = (episode, up, run, params, tune, score, replay, reproduce, study, reestimate, report,
            excite, identify, commission, rig, bag, ros, view)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``./ehs``."""
    p = argparse.ArgumentParser(prog='ehs', description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest='command', required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``./ehs``."""
    args = build_parser().parse_args(argv)
    # Both signals unwind the stack, so that every graph started is stopped on the way out.
    signal.signal(signal.SIGINT, raise_interrupted)
    signal.signal(signal.SIGTERM, raise_interrupted)
    try:
        return int(args.func(args))
    except ParameterError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except IdentificationError as exc:  # the data cannot give what was asked
        print(f'error: {exc}', file=sys.stderr)
        return 1
    except Interrupted as exc:
        print(f'\ninterrupted ({exc}): {args.command} stopped, its node processes with it',
              file=sys.stderr)
        return exc.exit_code

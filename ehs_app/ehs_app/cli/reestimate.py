"""Replay an episode into an observer with other settings: ``./ehs reestimate``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehs_observer.sources import MODES


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    re_ = sub.add_parser('reestimate', help='replay an episode into an observer with other '
                         'settings and compare its estimates')
    re_.add_argument('bag')
    re_.add_argument('--mode', default='kalman', choices=MODES)
    re_.add_argument('--set', action='append', metavar='NAME:=VALUE',
                     help='observer parameter, e.g. process_noise_v:=0.1 (repeatable)')
    re_.add_argument('--after', type=float, default=0.0, help='compare from this time on [s]')
    re_.set_defaults(func=cmd_reestimate)


def cmd_reestimate(a: argparse.Namespace) -> int:
    """Replay an episode into an observer with other settings; compare the estimates."""
    from ehs_app.reestimate import reestimate
    from ehs_episodes.bag_io import BagError
    from ehs_episodes.graph import init_ros
    init_ros()
    overrides = [f'mode:={a.mode}', *(a.set or [])]
    try:
        r = reestimate(Path(a.bag), overrides, after_s=a.after)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'{a.bag} re-estimated with {" ".join(overrides)}; RMS error against the '
          f'{r.against} (t >= {a.after:g} s):')
    print(f'  x2: new {r.rms_x2_new:10.2f} N/s   recorded {r.rms_x2_recorded:10.2f} N/s')
    print(f'  x3: new {r.rms_x3_new:10.2f} N     recorded {r.rms_x3_recorded:10.2f} N')
    return 0

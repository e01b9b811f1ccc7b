"""Excite, identify, tune in the twin, confirm on the rig: ``./ehs commission``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehs_app.cli.common import (
    Interrupted,
    add_episode_options,
    add_graph_options,
    default_bag,
    episode_spec,
    graph_options,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    from ehs_episodes.episode import EpisodeSpec
    from ehs_identification.excitation import excitation_spec
    from ehs_plant_sim.rig_effects import PROFILES
    c = sub.add_parser(
        'commission', help='excite -> identify -> tune in the twin -> confirm on the rig, '
        'resumable; writes commission.md',
        description='From a rig\'s first recording to confirmed gains. The episode options '
        '(--reference, --mode, --duration, --gains as the baseline) are those of the tuning '
        'and the confirmation; the rig options say which rig. Run it again with --resume DIR '
        'to continue where it stopped.')
    add_episode_options(c, EpisodeSpec(mode='kalman'))
    add_graph_options(c)
    ex = excitation_spec()
    c.add_argument('--excitation', default=ex.reference,
                   help='the excitation reference (default %(default)s)')
    c.add_argument('--excitation-duration', type=float, default=ex.duration_s,
                   help='[s] (default %(default)s)')
    c.add_argument('--structure', choices=PROFILES, default='rig',
                   help='the model identification fits (default %(default)s)')
    c.add_argument('--free', default='', help='comma-separated parameters to fit (default: '
                   "the structure's, as ./ehs identify)")
    c.add_argument('--particles', type=int, default=5)
    c.add_argument('--iterations', type=int, default=50)
    c.add_argument('--out', help='new run directory (default bags/commission-...)')
    c.add_argument('--namespace', default='', help="run the rig's graph under this namespace")
    c.add_argument('--resume', metavar='DIR', help='continue this run with its own settings')
    c.set_defaults(func=cmd_commission)


def cmd_commission(a: argparse.Namespace) -> int:
    """Run or resume the stages; print where the report is."""
    from ehs_app.commission import CommissionError, CommissionSettings, commission
    from ehs_pso_tuner.pso import PsoSettings
    if a.resume:
        out, settings = Path(a.resume), None
    else:
        out = Path(a.out) if a.out else default_bag('commission')
        settings = CommissionSettings(
            graph=graph_options(a), excitation=a.excitation,
            excitation_s=a.excitation_duration, structure=a.structure,
            free=tuple(n.strip() for n in a.free.split(',') if n.strip()),
            episode=episode_spec(a),
            pso=PsoSettings(particles=a.particles, iterations=a.iterations),
            namespace=a.namespace)
    try:
        state = commission(out, settings)
    except Interrupted as exc:
        print(f'\ninterrupted ({exc}): continue with ./ehs commission --resume {out}',
              file=sys.stderr)
        return exc.exit_code
    except CommissionError as exc:
        print(f'error: {exc}\nthe run is kept: continue it with --resume {out}', file=sys.stderr)
        return 1
    row = state['done']['confirm']['tuned']
    gains = ', '.join(f'{v:g}' for v in row['gains'])
    if row['rig_end'] == 'FAILED':
        print(f'tuned gains {gains} FAILED on the rig: {row["reason"]}')
    else:
        print(f'tuned gains {gains}: ITAE on the rig {row["rig"]["itae_n_s2"]:.4g}, in the '
              f'twin {row["twin"]["itae_n_s2"]:.4g}')
    print(f'report: {state["report"]}')
    return 0 if row['rig_end'] != 'FAILED' else 1

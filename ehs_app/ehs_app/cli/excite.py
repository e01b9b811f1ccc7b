"""An excitation episode for identification: ``./ehs excite``."""
from __future__ import annotations

import argparse
import sys

from ehs_app.cli.common import (
    add_episode_options,
    add_graph_options,
    default_bag,
    episode_spec,
    graph_options,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    from ehs_identification.excitation import excitation_spec
    e = sub.add_parser(
        'excite', help='record an excitation episode for ./ehs identify (checked against the '
        'safety limits and rehearsed in the twin first)',
        description='A closed-loop episode whose reference excites the plant (multisine, chirp '
        'or PRBS around an operating point) under conservative gains, recorded as a bag. '
        'Before it reaches the rig, its reference is checked against the safety.* limits and '
        'it is rehearsed in the twin on the model the nodes hold; the supervisor still guards '
        'the real run.')
    add_episode_options(e, excitation_spec())
    e.add_argument('--bag', help='rosbag2 directory to write (default bags/excite-...)')
    e.add_argument('--namespace', default='', help='run the graph under this namespace')
    add_graph_options(e)
    e.add_argument('--twin', action='store_true', help='in-process twin, no DDS')
    e.add_argument('--no-rehearsal', dest='rehearse', action='store_false',
                   help='skip the rehearsal in the twin (the reference check still runs)')
    e.add_argument('--json', help='also write the metrics to this JSON file')
    e.add_argument('--no-plot', dest='plot', action='store_false',
                   help='do not write episode.png next to the bag')
    e.set_defaults(func=cmd_excite)


def cmd_excite(a: argparse.Namespace) -> int:
    """Check, rehearse, then run and record the excitation."""
    from ehs_app.cli.episode import run_and_report
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_identification.excitation import check_reference, excitation_spec, rehearse
    spec = episode_spec(a)
    excitation_spec(spec.reference)  # refuses a reference that does not excite
    records = GraphRecords.for_graph(graph_options(a), a.namespace)
    check_reference(spec, records.safety)
    if a.rehearse:
        data = rehearse(spec, records)
        print(f'rehearsed in the twin: peak force {abs(data.force_n).max():.0f} N, peak P1 '
              f'{data.p1_pa.max():.4g} Pa, P2 {data.p2_pa.max():.4g} Pa: inside the limits',
              file=sys.stderr)
    a.bag = a.bag or str(default_bag('excite'))
    return run_and_report(spec, a, 'excite')

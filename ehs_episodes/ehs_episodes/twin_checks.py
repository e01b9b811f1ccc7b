"""How near a twin episode came to the rig's limits: the one check behind an excitation's
rehearsal and a rig session's screening (both run an episode in the twin first and keep it
off the rig if it would trip or chatter). No rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehs_episodes.episode import EpisodeData
from ehs_episodes.node_parameters import GraphRecords


@dataclass(frozen=True)
class TwinMargins:
    """How close a twin episode may come to each limit, as a share of the limit."""

    force: float                 # of safety.force_limit_n
    saturated: float             # of the samples, with the command on the valve's limit
    pressure: float = math.inf   # of each pressure's upper limit (inf: not checked)


def twin_hazards(data: EpisodeData, records: GraphRecords, margins: TwinMargins) -> list[str]:
    """Why ``data`` (a twin episode on ``records``) would not be safe on the rig, in words;
    empty if it would be: it ended early (a limit, the stroke, a safe hold), came past a
    margin, or kept the command on the valve's limits (chatter)."""
    out = []
    if not data.end.ok:
        out.append(f'the twin predicts {data.end.name.lower()}: {"; ".join(data.notes)}')
    if not len(data):
        return out
    lim = records.safety
    peak = float(np.max(np.abs(data.force_n)))
    if peak > margins.force * lim.force_limit_n:
        out.append(f'the twin reached {peak:.0f} N, above {100 * margins.force:.0f} % of '
                   'safety.force_limit_n')
    for name, x, hi in (('P1', data.p1_pa, lim.p1_max_pa), ('P2', data.p2_pa, lim.p2_max_pa)):
        if float(np.max(x)) > margins.pressure * hi:
            out.append(f'the twin reached {name} {float(np.max(x)):.4g} Pa, above '
                       f'{100 * margins.pressure:.0f} % of safety.{name.lower()}_max_pa')
    vlim = records.simulation.voltage_limit_v
    share = float(np.mean(np.abs(data.voltage_v) >= 0.999 * vlim))
    if share > margins.saturated:
        out.append(f'chatter: the command sat on the valve limit in {100 * share:.0f} % of the '
                   'samples (lower the gains or low-pass the force derivative)')
    return out

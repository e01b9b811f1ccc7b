"""Screening a rig session's candidates on the identified twin before they reach the rig.

A candidate whose episode, run first on the twin (the identified plant, the rig's own observer
and controller settings), ends on a safety
limit, the stroke or the controller's safe hold, comes near the force limit, or keeps the
valve on its limits (chatter) is not sent to the rig: it gets the penalty, with the reason and
the kind ``screened`` in the session log. No rclpy.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ehs_controller.backstepping import Gains
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_plant_sim.options import CLOCK_MODES
from ehs_pso_tuner.session import TuningSettings


@dataclass(frozen=True)
class ScreenLimits:
    """How close the twin's episode may come to a limit, as a share of it."""

    force: float = 0.9        # of safety.force_limit_n
    saturated: float = 0.2    # share of samples with the command on the valve's limit


class Screen:
    """The twin of the rig session: the identified plant (``settings.backend.screen_params``)
    under the observer and the controller the rig's own nodes hold (its graph's file)."""

    def __init__(self, settings: TuningSettings, limits: ScreenLimits = ScreenLimits()) -> None:
        self.settings = settings
        self.limits = limits
        graph = settings.backend.graph
        self.records = GraphRecords.for_graph(dataclasses.replace(
            graph, rig='sim', device='', key_file='', clock_mode=CLOCK_MODES[0],
            device_params_file=settings.backend.screen_params))

    def reason(self, gains: Gains) -> str:
        """Why the twin predicts that ``gains`` would trip or chatter on the rig ('' if not)."""
        data = run_twin(self.settings.spec(gains), self.records)
        if not data.end.ok:
            return f'the twin predicts {data.end.name.lower()}: {"; ".join(data.notes)}'
        lim = self.records.safety
        peak = float(np.max(np.abs(data.force_n))) if len(data) else 0.0
        if peak > self.limits.force * lim.force_limit_n:
            return (f'the twin predicts {peak:.0f} N, above {100 * self.limits.force:.0f} % of '
                    f'safety.force_limit_n')
        vlim = self.records.simulation.voltage_limit_v
        share = float(np.mean(np.abs(data.voltage_v) >= 0.999 * vlim)) if len(data) else 0.0
        if share > self.limits.saturated:
            return (f'the twin predicts chatter: the command on the valve limit in '
                    f'{100 * share:.0f} % of the samples')
        return ''

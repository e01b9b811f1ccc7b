"""Screening a rig session's candidates on the identified twin before they reach the rig.

A candidate whose episode, run first on the twin (the identified plant, the rig's own observer
and controller settings), ends on a safety limit, the stroke or the controller's safe hold,
comes near the force limit, or keeps the valve on its limits (chatter) is not sent to the rig:
it gets the penalty, with the reasons (:func:`ehs_episodes.twin_checks.twin_hazards`) and the
kind ``screened`` in the session log. No rclpy.
"""
from __future__ import annotations

import dataclasses

from ehs_controller.backstepping import Gains
from ehs_episodes.graph_options import Rig
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_checks import TwinMargins, twin_hazards
from ehs_plant_sim.options import CLOCK_MODES
from ehs_pso_tuner.session_settings import TuningSettings

# A candidate may come to 90 % of the force limit and keep the command on the valve's limits in
# a fifth of its samples (the pressures are left to the rig's supervisor).
SCREEN_MARGINS = TwinMargins(force=0.9, saturated=0.2)


class Screen:
    """The twin of the rig session: the identified plant (``settings.backend.screen_params``)
    under the observer and the controller the rig's own nodes hold (its graph's file)."""

    def __init__(self, settings: TuningSettings, margins: TwinMargins = SCREEN_MARGINS) -> None:
        self.settings = settings
        self.margins = margins
        graph = settings.backend.graph
        self.records = GraphRecords.for_graph(dataclasses.replace(
            graph, rig=Rig.SIM, device='', key_file='', clock_mode=CLOCK_MODES[0],
            device_params_file=settings.backend.screen_params))

    def reason(self, gains: Gains) -> str:
        """Why the twin predicts that ``gains`` would trip or chatter on the rig ('' if not)."""
        data = run_twin(self.settings.spec(gains), self.records)
        return '; '.join(twin_hazards(data, self.records, self.margins))

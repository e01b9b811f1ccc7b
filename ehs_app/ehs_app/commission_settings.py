"""What a commissioning run does: its settings, as stored in ``commission.json`` (a module of
its own: the run and its report both read it)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_identification.excitation import excitation_spec
from ehs_identification.free_parameters import default_free
from ehs_pso_tuner.pso import PsoSettings


@dataclass(frozen=True)
class CommissionSettings:
    """What a commissioning run does (stored in commission.json)."""

    graph: GraphOptions = field(default_factory=GraphOptions)
    excitation: str = excitation_spec().reference
    excitation_s: float = excitation_spec().duration_s
    structure: str = 'rig'               # the model identification fits
    free: tuple[str, ...] = ()           # () : the structure's defaults
    episode: EpisodeSpec = field(default_factory=lambda: EpisodeSpec(mode='kalman'))
    pso: PsoSettings = field(default_factory=lambda: PsoSettings(particles=5, iterations=50))
    namespace: str = ''                  # the rig's graph runs under it ('' : the root)

    def free_names(self) -> tuple[str, ...]:
        """The parameters to fit."""
        return self.free or default_free(self.structure)

    def to_json(self) -> dict[str, Any]:
        """JSON-able, for commission.json."""
        d = dataclasses.asdict(self)
        d['episode'] = self.episode.as_dict()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CommissionSettings:
        """Back from :meth:`to_json`."""
        ep = dict(d['episode'])
        ep['gains'] = Gains(*ep['gains'])
        pso = dict(d['pso'])
        pso['lower'], pso['upper'] = tuple(pso['lower']), tuple(pso['upper'])
        return cls(graph=GraphOptions(**d['graph']), excitation=d['excitation'],
                   excitation_s=d['excitation_s'], structure=d['structure'],
                   free=tuple(d['free']), episode=EpisodeSpec(**ep), pso=PsoSettings(**pso),
                   namespace=d.get('namespace', ''))

"""A tuning session's settings (``settings.json``): the episode, the fitness, the optimiser,
the backend; and what a resumed session runs with. No rclpy."""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ehs_common.metrics import FITNESS_KINDS
from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_pso_tuner.optimizers import OPTIMIZERS
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings

SETTINGS_FILE = 'settings.json'
PENALTY = 1e9


class SessionError(RuntimeError):
    """A session cannot start or resume; the message says why."""


BACKENDS = ('graph', 'twin')


@dataclass(frozen=True)
class BackendOptions:
    """Where a session's episodes run: the graph (deployed as ``graph`` says, ``workers``
    instances) or the in-process twin (episode bags only with ``twin_bags``)."""

    kind: str = BACKENDS[0]
    graph: GraphOptions = field(default_factory=GraphOptions)
    workers: int = 1
    twin_bags: bool = False
    # graph: screen each candidate on the twin of this identified model first; one predicted
    # to trip or chatter is not sent to the rig ('' : no screening)
    screen_params: str = ''
    # the address of a running Dask scheduler (tcp://HOST:PORT) to spread the episodes over;
    # with workers > 1 and no address, a local cluster of that many processes (graph
    # episodes: a graph instance in each worker process)
    cluster: str = ''

    def __post_init__(self) -> None:
        if self.kind not in BACKENDS:
            raise ParameterError(f'backend must be one of {", ".join(BACKENDS)}, got '
                                 f'{self.kind!r}')
        if self.kind == 'twin' and self.graph.realtime:
            raise ParameterError('the twin is the lockstep simulator: no bridge, no realtime')
        if self.workers < 1:
            raise ParameterError('workers must be >= 1')
        if self.screen_params and self.kind != 'graph':
            raise ParameterError('screening is for sessions on a rig (the graph backend)')
        if self.kind == 'graph' and self.graph.device and (self.workers > 1 or self.cluster):
            raise ParameterError('a real rig runs one episode at a time: no --workers or '
                                 '--cluster with --device')
        if self.screen_params and (self.workers > 1 or self.cluster):
            raise ParameterError('screening is for a session on a real rig, which runs on one '
                                 'graph instance: no --workers or --cluster with --screen')

    @property
    def distributed(self) -> bool:
        """Episodes through Dask (a local cluster or a running one): twin batches, or graph
        instances one per worker process."""
        return self.workers > 1 or bool(self.cluster)

    @property
    def keeps_bags(self) -> bool:
        """Every episode that ran has a bag."""
        return self.kind == 'graph' or self.twin_bags

    def describe(self) -> str:
        """One phrase for progress lines."""
        where = (f', Dask cluster {self.cluster}' if self.cluster else
                 f', {self.workers} local Dask workers' if self.workers > 1 else '')
        if self.kind == 'twin':
            return 'twin' + where
        screen = f', screened on {self.screen_params}' if self.screen_params else ''
        return f'graph, {self.graph.describe()}{where}{screen}'


@dataclass(frozen=True)
class TuningSettings:
    """Everything a session runs with: the episode every candidate runs (with its own gains),
    the fitness, the optimiser and the backend. ``pso`` holds every optimiser's budget
    (``particles`` candidates per iteration, ``iterations``), bounds and seed; its swarm
    coefficients are the PSO's alone."""

    episode: EpisodeSpec = field(default_factory=EpisodeSpec)
    fitness: str = FITNESS_KINDS[0]
    penalty: float = PENALTY
    force_limit_n: float = 3600.0  # 90 % of the force at the end of the stroke
    pso: PsoSettings = field(default_factory=PsoSettings)
    backend: BackendOptions = field(default_factory=BackendOptions)
    optimizer: str = OPTIMIZERS[0]  # pso | cma | de (ehs_pso_tuner.optimizers)
    # each candidate over scenarios (plant draws, noise seeds, references), one robust fitness
    robust: RobustSettings = field(default_factory=RobustSettings)

    def __post_init__(self) -> None:
        if self.robust.active and self.backend.kind != 'twin':
            raise ParameterError('robust sessions run in the twin (--twin): tune robustly in '
                                 'the twin of the identified model, then confirm on the rig')
        if self.optimizer not in OPTIMIZERS:
            raise ParameterError(f'optimizer must be one of {", ".join(OPTIMIZERS)}, got '
                                 f'{self.optimizer!r}')
        if self.optimizer == 'de' and self.pso.particles < 5:
            raise ParameterError('differential evolution needs --particles >= 5 (scipy)')
        if self.fitness not in FITNESS_KINDS:
            raise ParameterError(f'fitness must be one of {", ".join(FITNESS_KINDS)}')
        if not (math.isfinite(self.penalty) and self.penalty > 0):
            raise ParameterError('penalty must be a finite number > 0')

    def spec(self, gains: Gains) -> EpisodeSpec:
        """The episode spec for one candidate."""
        return dataclasses.replace(self.episode, gains=gains)

    def to_json(self) -> dict[str, Any]:
        """JSON-able dict (``settings.json``, the session bag)."""
        episode = self.episode.as_dict()
        del episode['gains']  # each evaluation has its own
        return {'episode': episode, 'fitness': self.fitness, 'penalty': self.penalty,
                'force_limit_n': self.force_limit_n, 'pso': self.pso.as_dict(),
                'backend': asdict(self.backend), 'optimizer': self.optimizer,
                'robust': self.robust.to_json()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TuningSettings:
        """Back from :meth:`to_json` (or from the flat settings.json of earlier versions)."""
        d = dict(d)
        if not isinstance(d.get('backend'), dict):
            d = _nested(d)
        pso = dict(d.pop('pso'))
        pso['lower'], pso['upper'] = tuple(pso['lower']), tuple(pso['upper'])
        backend = dict(d.pop('backend'))
        backend['graph'] = GraphOptions(**backend['graph'])
        robust = RobustSettings.from_json(d.pop('robust')) if 'robust' in d else \
            RobustSettings()
        return cls(episode=EpisodeSpec(**d.pop('episode')), pso=PsoSettings(**pso),
                   backend=BackendOptions(**backend), robust=robust, **d)

    @property
    def realtime(self) -> bool:
        """Episodes paced by the wall clock (the bridge always is): not reproducible exactly."""
        return self.backend.graph.realtime


def _nested(flat: dict[str, Any]) -> dict[str, Any]:
    """A settings.json written before the settings were composed: one flat dict."""
    episode_keys = {f.name for f in dataclasses.fields(EpisodeSpec)} - {'gains'}
    graph_keys = {f.name for f in dataclasses.fields(GraphOptions)}
    out: dict[str, Any] = {'episode': {k: flat.pop(k) for k in list(flat) if k in episode_keys}}
    graph = {k: flat.pop(k) for k in list(flat) if k in graph_keys}
    out['backend'] = {'kind': flat.pop('backend', BACKENDS[0]), 'graph': graph,
                      **{k: flat.pop(k) for k in ('workers', 'twin_bags') if k in flat}}
    return {**out, **flat}


def resumed_settings(saved: TuningSettings, now: TuningSettings) -> TuningSettings:
    """What a resumed session runs with: the ``saved`` settings, with how to run them taken
    from ``now`` (backend, deployment, workers, where the device is and its key, the bridge's
    port, the priority, the parameter file). What decides the result (the episode, the
    fitness, the swarm, the rig, its clock and plant) is the saved one. The CLI describes
    and the session runs this one record."""
    n, was = now.backend.graph, saved.backend.graph
    where = {k: getattr(n, k) for k in ('device', 'key_file', 'bridge_port', 'rt_priority',
                                        'params_file') if getattr(n, k)}
    graph = dataclasses.replace(was, deployment=n.deployment, **where)
    return dataclasses.replace(saved, backend=dataclasses.replace(now.backend, graph=graph))


def saved_settings(session: Path) -> TuningSettings:
    """The settings a session was started with (SessionError if it is none)."""
    path = session / SETTINGS_FILE
    if not path.exists():
        raise SessionError(f'{session} is not a tuning session (no {SETTINGS_FILE})')
    return TuningSettings.from_json(json.loads(path.read_text()))


def start_or_resume(session: Path, settings: TuningSettings, resume: bool) -> TuningSettings:
    """New session: write the settings. Resume: :func:`resumed_settings`."""
    if resume:
        return resumed_settings(saved_settings(session), settings)
    if session.exists() and any(session.iterdir()):
        raise SessionError(f'{session} exists and is not empty: use --resume to continue it, or '
                           'choose a new --session')
    session.mkdir(parents=True, exist_ok=True)
    (session / SETTINGS_FILE).write_text(json.dumps(settings.to_json(), indent=2))
    return settings

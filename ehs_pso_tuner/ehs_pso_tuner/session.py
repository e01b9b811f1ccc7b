"""Tuning sessions: the PSO driving episodes, a durable log, resume, and the session bag.

A session is a directory (under ``bags/`` by default):

    settings.json        what the session runs with (written once; a resume reads it back)
    evaluations.jsonl    one line per finished evaluation, flushed to the OS as it ends: the
                         record a resume replays (a SIGKILL of the tuner loses at most the
                         episode that was running; no fsync, so a power cut may lose more)
    episodes/itNNNN_pK/  the episode bags (rosbag2, MCAP)
    log/                 the session bag: /ehs/tuning/evaluation (ehs_interfaces/TuningEvaluation,
                         one per evaluation, stamped with its wall-clock end) and
                         /ehs/tuning/settings (std_msgs/String, the settings as JSON); rewritten
                         from evaluations.jsonl whenever a run of the session ends
    summary.json, tuning.png

Resume replays the log through a fresh optimiser (the PSO, CMA-ES or DE: ``optimizer``) with
the same seed: every logged evaluation must be exactly the candidate it asks for again
(checked), its fitness is told back, and evaluation goes on where the log ends. Episodes
run with the same noise seed (common random numbers), so the fitness is a function of the
gains alone and a resumed, a parallel and a serial session give the same result.

Fitness: ITAE (eq 21) by default on the measured force, or IAE, ISE, ITSE. An episode that
fails (plant fault, piston out of its stroke, a silent node, a timeout), whose force exceeds
``force_limit_n``, or whose fitness is not finite gets ``penalty`` (default 1e9, far above any
real score: |e| <= 4 kN over 2 s gives ITAE <= 8000 N s^2) and its reason is logged.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from ehs_common.metrics import FITNESS_KINDS
from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_pso_tuner.optimizers import OPTIMIZERS, AskTell, make_optimizer
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings

SETTINGS_FILE = 'settings.json'
LOG_FILE = 'evaluations.jsonl'
EVALUATION_TOPIC = '/ehs/tuning/evaluation'  # in the session bag (log/) and on replay
EVALUATION_TYPE = 'ehs_interfaces/msg/TuningEvaluation'  # its type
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

    def to_json(self) -> dict:
        """JSON-able dict (``settings.json``, the session bag)."""
        episode = self.episode.as_dict()
        del episode['gains']  # each evaluation has its own
        return {'episode': episode, 'fitness': self.fitness, 'penalty': self.penalty,
                'force_limit_n': self.force_limit_n, 'pso': self.pso.as_dict(),
                'backend': asdict(self.backend), 'optimizer': self.optimizer,
                'robust': self.robust.to_json()}

    @classmethod
    def from_json(cls, d: dict) -> TuningSettings:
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


def _nested(flat: dict) -> dict:
    """A settings.json written before the settings were composed: one flat dict."""
    episode_keys = {f.name for f in dataclasses.fields(EpisodeSpec)} - {'gains'}
    graph_keys = {f.name for f in dataclasses.fields(GraphOptions)}
    out: dict = {'episode': {k: flat.pop(k) for k in list(flat) if k in episode_keys}}
    graph = {k: flat.pop(k) for k in list(flat) if k in graph_keys}
    out['backend'] = {'kind': flat.pop('backend', BACKENDS[0]), 'graph': graph,
                      **{k: flat.pop(k) for k in ('workers', 'twin_bags') if k in flat}}
    return {**out, **flat}


@dataclass(frozen=True)
class Candidate:
    """One evaluation to run."""

    index: int
    iteration: int
    particle: int
    gains: tuple[float, float, float]

    @property
    def bag_name(self) -> str:
        """Episode bag directory, relative to the session."""
        return f'episodes/it{self.iteration:04d}_p{self.particle}'


class OutcomeKind(str, Enum):
    """How an evaluation's fitness came about (logged as its value)."""

    SCORED = 'scored'              # the fitness of its episode
    PENALTY = 'penalty'            # the gains failed the episode (or a limit): the penalty
    GRAPH_FAILED = 'graph_failed'  # no episode ran on any graph instance: penalty, no bag
    SCREENED = 'screened'          # the identified twin predicted a trip: not run, penalty


@dataclass(frozen=True)
class ScenarioScore:
    """One scenario's episode of a robust evaluation (logged with it)."""

    scenario: int
    fitness: float
    status: str
    bag: str = ''


@dataclass(frozen=True)
class Outcome:
    """What evaluating a candidate gave (a robust one: the rule's fitness of its scenarios)."""

    fitness: float
    status: str = 'ok'
    bag: str = ''
    wall_s: float = 0.0
    kind: OutcomeKind = OutcomeKind.SCORED
    scenarios: tuple[ScenarioScore, ...] = ()


class Evaluator(Protocol):
    """Runs candidates: serially or in parallel, on the graph or in the twin."""

    def evaluate(self, candidates: list[Candidate], session: Path,
                 done: Callable[[Candidate, Outcome], None]) -> None: ...

    def close(self) -> None: ...


class Scored(NamedTuple):
    """An episode's fitness, the status logged with it, and how it came about."""

    fitness: float
    status: str
    kind: OutcomeKind


def fitness_of(data: EpisodeData, s: TuningSettings) -> Scored:
    """The fitness of an episode's samples, with the documented penalties."""
    def penalty(why: str) -> Scored:
        return Scored(s.penalty, f'penalty: {why}', OutcomeKind.PENALTY)
    if not data.end.ok:
        return penalty(f'{data.end.name.lower()}: ' + '; '.join(data.notes))
    if len(data) < s.episode.samples:
        return penalty(f'only {len(data)} samples')
    peak = float(np.nanmax(np.abs(data.force_n))) if len(data) else math.inf
    if not math.isfinite(peak) or peak > s.force_limit_n:
        return penalty(f'force reached {peak:.0f} N (limit {s.force_limit_n:g} N)')
    f = data.metrics().fitness(s.fitness)
    if not math.isfinite(f):
        return penalty(f'{s.fitness} is {f}')
    return Scored(f, 'ok', OutcomeKind.SCORED)


@dataclass
class LogEntry:
    """One line of evaluations.jsonl."""

    evaluation: int
    iteration: int
    particle: int
    gains: list[float]
    fitness: float
    status: str
    bag: str
    wall_s: float
    best_fitness: float
    best_gains: list[float]
    ended_unix_s: float
    kind: str = ''  # OutcomeKind value ('' in logs written before it existed)
    scenarios: list[dict] = field(default_factory=list)  # ScenarioScore fields (robust only)


def read_log(session: Path) -> list[LogEntry]:
    """The logged evaluations, in order.

    A last line without its newline is one the tuner was killed while writing: ignored (it
    is written with one system call, so this does not happen on a SIGKILL). Any other line
    that is not a complete evaluation, or out of sequence, raises :class:`SessionError`
    naming it.
    """
    path = session / LOG_FILE
    if not path.exists():
        return []
    text = path.read_text(errors='replace')
    lines = text.split('\n')
    if lines and lines[-1] == '':
        lines.pop()
    elif lines:
        lines.pop()  # torn: no newline at its end
    out: list[LogEntry] = []
    for number, line in enumerate(lines, 1):
        try:
            e = LogEntry(**json.loads(line))
        except (json.JSONDecodeError, TypeError) as exc:
            raise SessionError(f'{path}: line {number} is not a complete evaluation '
                               f'({type(exc).__name__}: {str(exc)[:80]})') from None
        if e.evaluation != len(out):
            raise SessionError(f'{path}: line {number} is evaluation {e.evaluation}, '
                               f'expected {len(out)}')
        out.append(e)
    return out


class SessionLog:
    """Appends evaluations, each line one write(2) to an O_APPEND file: after a SIGKILL at
    any moment a line is whole or absent (tested)."""

    def __init__(self, session: Path, entries: list[LogEntry]) -> None:
        self.entries = list(entries)
        self._fd = os.open(session / LOG_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self.best = min(((e.fitness, e.gains) for e in entries), default=(math.inf, []))

    def append(self, c: Candidate, o: Outcome) -> LogEntry:
        """Log one finished evaluation."""
        if o.fitness < self.best[0]:
            self.best = (o.fitness, list(c.gains))
        e = LogEntry(c.index, c.iteration, c.particle, list(c.gains), o.fitness, o.status, o.bag,
                     o.wall_s, self.best[0], self.best[1], time.time(), o.kind.value,
                     [asdict(s) for s in o.scenarios])
        line = (json.dumps(asdict(e)) + '\n').encode()
        if os.write(self._fd, line) != len(line):  # a regular file takes it whole, or fails
            raise SessionError(f'short write to {LOG_FILE} (disk full?)')
        self.entries.append(e)
        return e

    def close(self) -> None:
        """Close the file."""
        os.close(self._fd)


@dataclass
class SessionResult:
    """How a session ended."""

    best_gains: tuple[float, float, float]
    best_fitness: float
    evaluations: int
    new_evaluations: int
    iterations: int
    wall_s: float
    penalties: int


def _check_settings(session: Path, settings: TuningSettings, resume: bool) -> TuningSettings:
    """New session: write the settings. Resume: the saved ones, with this run's backend."""
    path = session / SETTINGS_FILE
    if resume:
        if not path.exists():
            raise SessionError(f'{session} is not a tuning session (no {SETTINGS_FILE})')
        saved = TuningSettings.from_json(json.loads(path.read_text()))
        # How to run (backend, deployment, workers, where the device is) may change on
        # resume; what decides the result (the episode, the fitness, the swarm, the rig and
        # its clock) may not.
        now, was = settings.backend.graph, saved.backend.graph
        where = {k: getattr(now, k) for k in ('device', 'key_file', 'bridge_port',
                                              'rt_priority', 'params_file') if getattr(now, k)}
        graph = dataclasses.replace(was, deployment=now.deployment, **where)
        return dataclasses.replace(saved, backend=dataclasses.replace(settings.backend,
                                                                      graph=graph))
    if session.exists() and any(session.iterdir()):
        raise SessionError(f'{session} exists and is not empty: use --resume to continue it, or '
                           'choose a new --session')
    session.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(settings.to_json(), indent=2))
    return settings


def _replay(opt: AskTell, entries: list[LogEntry]) -> dict[tuple[int, int], LogEntry]:
    """Tell the optimiser every complete logged iteration; return the entries of a partial
    one. Each logged candidate must be exactly the one the optimiser asks for again."""
    by_key = {(e.iteration, e.particle): e for e in entries}
    n = opt.settings.particles
    while not opt.done:
        it = opt.iteration
        got = [g for p in range(n) if (g := by_key.get((it, p))) is not None]
        if len(got) < n:
            break
        x = opt.ask()
        for p, e in enumerate(got):
            if not np.allclose(x[p], e.gains, rtol=0, atol=0):
                raise SessionError(f'the log does not match the optimiser at iteration {it}, '
                                   f'candidate {p}: logged {e.gains}, asked {list(x[p])} '
                                   '(settings or code changed since the session started?)')
        opt.tell([e.fitness for e in got])
    it = opt.iteration
    return {k: e for k, e in by_key.items() if k[0] == it}


def run_session(session: Path, settings: TuningSettings, evaluator_factory: Callable[
        [TuningSettings], Evaluator], *, resume: bool = False,
        progress: Callable[[int, int, float, int, float], None] | None = None) -> SessionResult:
    """Run (or resume) a session to its end; returns the best gains and the counts."""
    t0 = time.monotonic()
    settings = _check_settings(session, settings, resume)
    entries = read_log(session)
    opt = make_optimizer(settings.optimizer, settings.pso)
    try:
        partial = _replay(opt, entries)
    except BaseException:
        opt.close()
        raise
    logged = {(e.iteration, e.particle) for e in entries}
    # Bags of episodes that never made it into the log (killed mid-episode) are stale.
    episodes = session / 'episodes'
    if episodes.exists():
        keep = {e.bag for e in entries}
        for d in episodes.iterdir():
            if f'episodes/{d.name}' not in keep:
                shutil.rmtree(d, ignore_errors=True)
    log = SessionLog(session, entries)
    evaluator = evaluator_factory(settings) if not opt.done else None
    new = 0
    try:
        n = settings.pso.particles
        while not opt.done:
            it = opt.iteration
            x = opt.ask()
            results: dict[int, float] = {p: e.fitness for (i, p), e in partial.items() if i == it}
            todo = [Candidate(len(log.entries) + k, it, p, _gains(x[p]))
                    for k, p in enumerate(p for p in range(n) if (it, p) not in logged)]

            def done(c: Candidate, o: Outcome, results: dict[int, float] = results) -> None:
                nonlocal new
                log.append(Candidate(len(log.entries), c.iteration, c.particle, c.gains), o)
                results[c.particle] = o.fitness
                new += 1

            if todo:
                assert evaluator is not None  # made unless the swarm was done
                evaluator.evaluate(todo, session, done)
            opt.tell([results[p] for p in range(n)])
            partial = {}
            if progress is not None:
                progress(opt.iteration, settings.pso.iterations, opt.best[1], new,
                         time.monotonic() - t0)
    finally:
        opt.close()
        log.close()
        if evaluator is not None:
            evaluator.close()
        write_session_bag(session, settings)
    best_x, best_f = opt.best
    result = SessionResult(_gains(best_x), best_f, len(log.entries), new,
                           opt.iteration, time.monotonic() - t0,
                           sum(1 for e in log.entries if e.status != 'ok'))
    (session / 'summary.json').write_text(json.dumps({
        **asdict(result), 'optimizer': settings.optimizer, 'pbest': settings.pso.pbest,
        'fitness': settings.fitness,
        'backend': settings.backend.kind, 'deployment': settings.backend.graph.deployment,
        'workers': settings.backend.workers}, indent=2))
    return result


def _gains(x: np.ndarray) -> tuple[float, float, float]:
    """A swarm position as (k1, k2, k3)."""
    return float(x[0]), float(x[1]), float(x[2])


def evaluation_cdr(e: LogEntry, settings: TuningSettings) -> tuple[int, bytes]:
    """One logged evaluation as a serialized TuningEvaluation, and its wall-clock stamp [ns]
    (the session bag's messages and the live view's)."""
    from ehs_episodes.bag_io import typestore

    ts = typestore()
    t = ts.types
    ns = int(e.ended_unix_s * 1e9)
    msg = t[EVALUATION_TYPE](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id=''),
        iteration=e.iteration, particle=e.particle, evaluation=e.evaluation,
        gains=np.array(e.gains), fitness=e.fitness, fitness_kind=settings.fitness,
        status=e.status, best_fitness=e.best_fitness,
        best_gains=np.array(e.best_gains or [math.nan] * 3),
        pbest_mode=settings.pso.pbest, bag=e.bag, wall_s=e.wall_s)
    return ns, bytes(ts.serialize_cdr(msg, EVALUATION_TYPE))


def write_session_bag(session: Path, settings: TuningSettings) -> Path:
    """(Re)write log/ from evaluations.jsonl: one TuningEvaluation per evaluation + settings."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from ehs_episodes.bag_io import typestore

    entries = read_log(session)
    out = session / 'log'
    # Written aside, then moved in whole; rosbags names the .mcap after its directory, so
    # the directory aside is called log too (its file stays log.mcap once moved).
    aside = session / '.log-writing'
    shutil.rmtree(aside, ignore_errors=True)
    aside.mkdir()
    tmp = aside / 'log'
    ts = typestore()
    t = ts.types
    writer = Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        c_eval = writer.add_connection(EVALUATION_TOPIC,
                                       EVALUATION_TYPE, typestore=ts)
        c_set = writer.add_connection('/ehs/tuning/settings', 'std_msgs/msg/String', typestore=ts)
        first = int((entries[0].ended_unix_s if entries else time.time()) * 1e9)
        writer.write(c_set, first, ts.serialize_cdr(t['std_msgs/msg/String'](
            data=json.dumps(settings.to_json())), 'std_msgs/msg/String'))
        for e in entries:
            ns, raw = evaluation_cdr(e, settings)
            writer.write(c_eval, ns, raw)
    finally:
        writer.close()
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    aside.rmdir()
    return out

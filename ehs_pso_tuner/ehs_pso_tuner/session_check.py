"""``./ehs score SESSION``: every logged evaluation checked against what its bag recorded.

Each line of evaluations.jsonl must be whole and in sequence; an evaluation that ran an
episode in a session that keeps bags must have its bag; the bag's recorded episode options
(gains, reference, mode, noise seed, length) must be the logged ones and the session's; the
fitness re-scored from the bag must be the logged one (in a robust session: each scenario's,
and the rule's fitness of them the logged one); and the session bag (log/) must hold the
same evaluations as evaluations.jsonl. Every disagreement is reported with its line. No
rclpy.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_controller.backstepping import Gains
from ehs_episodes.bag_io import BagError, episode_options, read_episode, typestore
from ehs_episodes.node_parameters import GraphRecords
from ehs_pso_tuner.robust import Scenario
from ehs_pso_tuner.session import fitness_of
from ehs_pso_tuner.session_bag import EVALUATION_TOPIC
from ehs_pso_tuner.session_log import LogEntry, OutcomeKind, ScenarioScore, read_log
from ehs_pso_tuner.session_settings import SETTINGS_FILE, SessionError, TuningSettings


@dataclass
class SessionCheck:
    """What a check of a session found."""

    evaluations: int = 0
    rescored: int = 0
    without_bag: int = 0
    problems: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def _options_problems(e: LogEntry, options: dict[str, Any] | None,
                      s: TuningSettings) -> list[str]:
    if options is None:
        return ['the bag records no episode options (gains, reference, ...)']
    out = []
    if [float(g) for g in options.get('gains', [])] != [float(g) for g in e.gains]:
        out.append(f'logged gains {e.gains} but the bag recorded {options.get("gains")}')
    want = s.spec(Gains(*e.gains)).as_dict()
    for key in ('reference', 'duration_s', 'period_s', 'noise', 'seed', 'mode',
                'derivative_cutoff_hz'):
        if options.get(key) != want[key]:
            out.append(f'the bag recorded {key} = {options.get(key)!r}, the session runs '
                       f'{want[key]!r}')
    return out


def _log_bag(session: Path) -> list[Any]:
    """The TuningEvaluation messages of the session bag, in order (raises BagError)."""
    from rosbags.highlevel import AnyReader
    path = session / 'log'
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path} is missing: the session bag is written when a run ends')
    with AnyReader([path], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == EVALUATION_TOPIC]
        return [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(conns)]


def _log_bag_problems(session: Path, entries: list[LogEntry]) -> list[str]:
    try:
        msgs = _log_bag(session)
    except Exception as exc:  # noqa: BLE001 (rosbags raises many kinds)
        return [f'session bag: {exc}']
    out = []
    if len(msgs) != len(entries):
        out.append(f'session bag: {len(msgs)} evaluations, evaluations.jsonl {len(entries)}')
    for number, (e, m) in enumerate(zip(entries, msgs, strict=False), 1):
        got = (m.evaluation, m.iteration, m.particle, list(np.asarray(m.gains, float)),
               m.fitness, m.status, m.bag)
        want = (e.evaluation, e.iteration, e.particle, [float(g) for g in e.gains],
                e.fitness, e.status, e.bag)
        if got != want:
            out.append(f'line {number}: evaluations.jsonl has {want}, the session bag {got}')
    return out


def _check_scenarios(session: Path, settings: TuningSettings, scenarios: list[Scenario],
                     e: LogEntry, where: str, out: SessionCheck,
                     problem: Callable[[str], None], log: Callable[[str], None]) -> None:
    """A robust evaluation: every scenario logged (the session's set), each one's bag
    re-scored where the session keeps bags, and the rule's fitness of the logged scores."""
    logged = [ScenarioScore(**d) for d in e.scenarios]
    if [s.scenario for s in logged] != [sc.index for sc in scenarios]:
        problem(f'{where}: logs scenarios {[s.scenario for s in logged]}, the session runs '
                f'{[sc.index for sc in scenarios]}')
        return
    f = settings.robust.aggregate([s.fitness for s in logged], [s.failed for s in logged],
                                  settings.penalty)
    if not math.isclose(f, e.fitness, rel_tol=1e-12, abs_tol=1e-12):
        problem(f'{where}: logged fitness {e.fitness!r}, its scenarios give {f!r} '
                f'({settings.robust.rule})')
    for s, sc in zip(logged, scenarios, strict=True):
        here = f'{where}, scenario {s.scenario} ({s.bag or "no bag"})'
        if not s.bag:
            out.without_bag += 1
            if settings.backend.keeps_bags:
                problem(f'{here}: no bag, but this session keeps one for every episode')
            continue
        scenario_settings = dataclasses.replace(settings, episode=dataclasses.replace(
            settings.episode, seed=sc.seed, reference=sc.reference))
        _rescore(session, s.bag, e, s.fitness, scenario_settings, here, out, problem, log)


def _rescore(session: Path, bag: str, e: LogEntry, logged: float, settings: TuningSettings,
             where: str, out: SessionCheck, problem: Callable[[str], None],
             log: Callable[[str], None]) -> None:
    """One bag: readable, recorded with the options ``settings`` runs, and re-scored to the
    ``logged`` fitness."""
    try:
        data = read_episode(session / bag)
        options = episode_options(session / bag)
    except BagError as exc:
        problem(f'{where}: {exc}')
        return
    if data.cut_short:
        log(f'  {where}: ' + '; '.join(data.notes))
    for text in _options_problems(e, options, settings):
        problem(f'{where}: {text}')
    got = fitness_of(data, settings).fitness
    out.rescored += 1
    if not math.isclose(got, logged, rel_tol=1e-12, abs_tol=1e-12):
        problem(f'{where}: logged fitness {logged!r}, the bag gives {got!r}')


def check_session(session: Path, log: Callable[[str], None] = print) -> SessionCheck:
    """Check a session (see the module docstring); ``log`` gets a line per problem."""
    t0 = time.perf_counter()
    out = SessionCheck()

    def problem(text: str) -> None:
        out.problems.append(text)
        log(f'  {text}')
    settings = TuningSettings.from_json(json.loads((session / SETTINGS_FILE).read_text()))
    try:
        entries = read_log(session)
    except SessionError as exc:
        problem(str(exc))
        out.wall_s = time.perf_counter() - t0
        return out
    out.evaluations = len(entries)
    keeps_bags = settings.backend.keeps_bags
    scenarios = settings.robust.scenarios(
        GraphRecords.for_graph(settings.backend.graph), settings.episode.seed,
        settings.episode.reference) if settings.robust.active else []
    for number, e in enumerate(entries, 1):
        where = f'line {number} (evaluation {e.evaluation}, {e.bag or "no bag"})'
        if scenarios:
            _check_scenarios(session, settings, scenarios, e, f'line {number} (evaluation '
                             f'{e.evaluation})', out, problem, log)
            continue
        if not e.bag:
            out.without_bag += 1
            # No episode ran for these: no graph instance could, or the screen held it back.
            if keeps_bags and e.kind not in (OutcomeKind.GRAPH_FAILED.value,
                                             OutcomeKind.SCREENED.value):
                problem(f'{where}: no bag, but this session keeps one for every episode '
                        f'that ran (logged as {e.kind or "?"}, fitness {e.fitness!r})')
            continue
        _rescore(session, e.bag, e, e.fitness, settings, where, out, problem, log)
    for text in _log_bag_problems(session, entries):
        problem(text)
    out.wall_s = time.perf_counter() - t0
    return out

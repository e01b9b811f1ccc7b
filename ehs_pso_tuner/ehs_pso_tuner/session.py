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

import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from ehs_episodes.episode import EpisodeData
from ehs_pso_tuner.optimizers import AskTell, make_optimizer
from ehs_pso_tuner.session_bag import write_session_bag
from ehs_pso_tuner.session_log import (
    Candidate,
    LogEntry,
    Outcome,
    OutcomeKind,
    SessionLog,
    read_log,
)
from ehs_pso_tuner.session_settings import SessionError, TuningSettings, start_or_resume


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
class SessionResult:
    """How a session ended."""

    best_gains: tuple[float, float, float]
    best_fitness: float
    evaluations: int
    new_evaluations: int
    iterations: int
    wall_s: float
    penalties: int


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
    settings = start_or_resume(session, settings, resume)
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
                           sum(1 for e in log.entries
                               if e.outcome_kind is not OutcomeKind.SCORED))
    (session / 'summary.json').write_text(json.dumps({
        **asdict(result), 'optimizer': settings.optimizer, 'pbest': settings.pso.pbest,
        'fitness': settings.fitness,
        'backend': settings.backend.kind, 'deployment': settings.backend.graph.deployment,
        'workers': settings.backend.workers}, indent=2))
    return result


def _gains(x: np.ndarray) -> tuple[float, float, float]:
    """A swarm position as (k1, k2, k3)."""
    return float(x[0]), float(x[1]), float(x[2])

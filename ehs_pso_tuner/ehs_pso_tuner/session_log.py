"""A tuning session's durable log (``evaluations.jsonl``): the candidates, their outcomes,
one line per finished evaluation written with one system call. No rclpy."""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from ehs_pso_tuner.session_settings import SessionError

LOG_FILE = 'evaluations.jsonl'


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
    failed: bool = False  # not scored (penalised, no graph, screened): failures-then-cvar


@dataclass(frozen=True)
class Outcome:
    """What evaluating a candidate gave (a robust one: the rule's fitness of its scenarios)."""

    fitness: float
    status: str = 'ok'
    bag: str = ''
    wall_s: float = 0.0
    kind: OutcomeKind = OutcomeKind.SCORED
    scenarios: tuple[ScenarioScore, ...] = ()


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
    # ScenarioScore fields (robust only)
    scenarios: list[dict[str, Any]] = field(default_factory=list)

    @property
    def outcome_kind(self) -> OutcomeKind:
        """How its fitness came about (in a log older than ``kind``, the status's word)."""
        if self.kind:
            return OutcomeKind(self.kind)
        return OutcomeKind.SCORED if self.status == 'ok' else OutcomeKind.PENALTY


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

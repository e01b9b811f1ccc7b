"""Robust fitness: each candidate scored over a set of scenarios, and one number from them.

A scenario is one episode of the candidate's gains on one simulated plant (the nominal one,
or a draw with some plant values moved within stated relative ranges or within the 95 %
intervals that identification wrote), with one noise seed and one reference. The nodes'
model (the observer's and the controller's plant) stays as it is: a draw is a rig that
differs from the model the gains are tuned on. The set is the product of
the plant draws (or the nominal plant), the noise seeds and the references, fixed by the
settings alone, so a resumed session scores over the very same scenarios.

Rules (``--robust``): ``mean``, ``worst`` (the largest), or ``cvar:ALPHA``, the mean of the
worst ceil(ALPHA n) scores (the conditional value at risk at level ALPHA). A penalised
scenario enters with the penalty. ``failures-then-cvar:ALPHA`` ranks by the number of failed
scenarios first and by the CVaR among equals: when every candidate fails somewhere, a CVaR
over penalties is flat and gives the swarm nothing to follow; the count does. One number, as
the optimisers need: failures x (penalty + 1) + CVaR, ordered as the pair is because no CVaR
exceeds the penalty (every score is at most the penalty: ITAEs are thousands, the penalty
1e9). Pure numpy/scipy, no rclpy.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehs_common.parameters import ParameterError, replace_validated
from ehs_episodes.node_parameters import GraphRecords

RULES = ('mean', 'worst', 'cvar', 'failures-then-cvar')
LEVELLED = ('cvar', 'failures-then-cvar')  # the rules that take :ALPHA


@dataclass(frozen=True)
class Scenario:
    """One episode's conditions: the plant values moved, the noise seed, the reference."""

    index: int
    seed: int
    reference: str
    plant_values: tuple[tuple[str, float], ...] = ()  # (name, value in its unit)

    def records(self, nominal: GraphRecords) -> GraphRecords:
        """What the graph's nodes would hold in this scenario: only the simulated plant moves."""
        return moved_plant(nominal, dict(self.plant_values))


def moved_plant(records: GraphRecords, values: dict[str, float]) -> GraphRecords:
    """``records`` with simulated-plant values set (Table 1 or the rig effects; validated as
    wholes, raises ParameterError); the observer's and controller's models are unchanged."""
    plant = {k: v for k, v in values.items() if hasattr(records.plant, k)}
    effects = {k: v for k, v in values.items() if hasattr(records.effects, k)}
    unknown = sorted(set(values) - set(plant) - set(effects))
    if unknown:
        raise ParameterError(f'not a simulated plant value: {", ".join(unknown)}')
    return dataclasses.replace(records, plant=replace_validated(records.plant, **plant),
                               effects=replace_validated(records.effects, **effects))


@dataclass(frozen=True)
class RobustSettings:
    """Which scenarios each candidate runs, and how their scores become one fitness.

    ``rule`` '' is the nominal session: one episode, the episode's own seed and reference.
    """

    rule: str = ''
    plant_draws: int = 0     # plant draws (Latin hypercube over ``vary`` and ``intervals``)
    vary: tuple[tuple[str, float], ...] = ()  # (plant value, relative +/- range)
    # (plant value, low, high in its unit): identification's intervals (``--vary-intervals``)
    intervals: tuple[tuple[str, float, float], ...] = ()
    seeds: tuple[int, ...] = ()              # noise seeds; (): the episode's
    references: tuple[str, ...] = ()         # references; (): the episode's
    draw_seed: int = 0

    def __post_init__(self) -> None:
        reasons = []
        if self.rule:
            try:
                self.alpha  # noqa: B018 (parses the rule)
            except ParameterError as exc:
                reasons.append(str(exc))
        elif self.plant_draws or self.vary or self.seeds or self.references:
            reasons.append('scenarios need a rule: --robust mean|worst|cvar:ALPHA|'
                           'failures-then-cvar:ALPHA')
        if self.plant_draws < 0:
            reasons.append('plant_draws must be >= 0')
        if bool(self.plant_draws) != bool(self.vary or self.intervals):
            reasons.append('plant draws need ranges to vary (--vary NAME=FRACTION,... or '
                           '--vary-intervals FILE) and ranges need --plant-draws N >= 1')
        for name, low, high in self.intervals:
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                reasons.append(f'the interval of {name} must be finite with low < high, got '
                               f'[{low}, {high}]')
        names = [n for n, _ in self.vary] + [n for n, _, _ in self.intervals]
        if len(set(names)) != len(names):
            reasons.append(f'each plant value varies once, got {", ".join(names)}')
        for name, fraction in self.vary:
            if not (math.isfinite(fraction) and 0 < fraction < 1):
                reasons.append(f'the range of {name} must be a fraction in (0, 1), got '
                               f'{fraction}')
        if reasons:
            raise ParameterError('; '.join(reasons))

    @property
    def active(self) -> bool:
        """More than the nominal episode (a rule is set)."""
        return bool(self.rule)

    @property
    def alpha(self) -> float:
        """The share of the worst scores the rule averages (mean 1, worst 0 = the largest)."""
        kind, _, level = self.rule.partition(':')
        if kind not in RULES or bool(level) != (kind in LEVELLED):
            raise ParameterError(f'robust rule must be mean, worst, cvar:ALPHA or '
                                 f'failures-then-cvar:ALPHA, got {self.rule!r}')
        if kind == 'mean':
            return 1.0
        if kind == 'worst':
            return 0.0
        try:
            a = float(level)
        except ValueError:
            a = math.nan
        if not 0 < a <= 1:
            raise ParameterError(f'cvar level must be in (0, 1], got {level!r}')
        return a

    def scenarios(self, records: GraphRecords, seed: int, reference: str) -> list[Scenario]:
        """The scenario set (``seed``, ``reference``: the episode's own, used where the
        settings give none). Raises ParameterError naming a draw no record accepts."""
        draws: list[tuple[tuple[str, float], ...]] = [()]
        if self.plant_draws:
            from scipy.stats import qmc
            u = qmc.LatinHypercube(d=len(self.vary) + len(self.intervals),
                                   seed=self.draw_seed).random(self.plant_draws)
            draws = []
            for row in u:
                values = tuple((name, _current(records, name) * (1.0 + f * (2.0 * x - 1.0)))
                               for (name, f), x in zip(self.vary, row[:len(self.vary)],
                                                       strict=True))
                values += tuple((name, low + (high - low) * x) for (name, low, high), x
                                in zip(self.intervals, row[len(self.vary):], strict=True))
                try:
                    moved_plant(records, dict(values))
                except ParameterError as exc:
                    raise ParameterError(f'plant draw {values}: {exc}') from None
                draws.append(values)
        out: list[Scenario] = []
        for values in draws:
            for s in self.seeds or (seed,):
                for ref in self.references or (reference,):
                    out.append(Scenario(len(out), s, ref, values))
        return out

    @property
    def counts_failures(self) -> bool:
        """The rule ranks by failed scenarios first (``failures-then-cvar``)."""
        return self.rule.partition(':')[0] == 'failures-then-cvar'

    def aggregate(self, scores: Sequence[float], failed: Sequence[bool] = (),
                  penalty: float = math.nan) -> float:
        """The robust fitness of one candidate's scenario scores; ``failed`` (one flag per
        score) and the session's ``penalty`` are needed by ``failures-then-cvar``."""
        f = np.sort(np.asarray(scores, dtype=float))[::-1]  # worst first
        if len(f) == 0:
            raise ValueError('no scenario scores')
        k = max(1, math.ceil(self.alpha * len(f) - 1e-9))  # worst: the largest alone
        cvar = float(np.mean(f[:k]))
        if not self.counts_failures:
            return cvar
        if len(failed) != len(f) or not (math.isfinite(penalty) and penalty > 0):
            raise ValueError('failures-then-cvar needs a failed flag per score and the penalty')
        return sum(bool(x) for x in failed) * (penalty + 1.0) + cvar

    def to_json(self) -> dict[str, Any]:
        """JSON-able (settings.json)."""
        return {'rule': self.rule, 'plant_draws': self.plant_draws,
                'vary': [list(v) for v in self.vary],
                'intervals': [list(v) for v in self.intervals], 'seeds': list(self.seeds),
                'references': list(self.references), 'draw_seed': self.draw_seed}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RobustSettings:
        """Back from :meth:`to_json`."""
        return cls(rule=d['rule'], plant_draws=d['plant_draws'],
                   vary=tuple((str(n), float(f)) for n, f in d['vary']),
                   intervals=tuple((str(n), float(lo), float(hi))
                                   for n, lo, hi in d.get('intervals', [])),
                   seeds=tuple(int(s) for s in d['seeds']),
                   references=tuple(d['references']), draw_seed=d['draw_seed'])


def _current(records: GraphRecords, name: str) -> float:
    for record in (records.plant, records.effects):
        if hasattr(record, name):
            return float(getattr(record, name))
    raise ParameterError(f'not a simulated plant value: {name}')

"""Particle swarm optimisation with an ask/tell interface (eqs 19-20, Table 2). Pure numpy.

One iteration evaluates every particle once. The caller asks for the positions of the
current iteration, evaluates them in any order (serially, on several graphs, in the twin) and
tells the fitnesses back in particle order; the swarm then moves:

    v <- w v + c1 r1 (Pbest - x) + c2 r2 (Gbest - x)       (eq 19; r1, r2 ~ U(0, 1) per component)
    x <- x + v                                              (eq 20)

``pbest`` chooses what Pbest means (PAPER-NOTES 8): ``personal`` is the standard PSO of refs
[22, 23] (each particle's own best position so far); ``iteration`` is the paper's section 3.3
(iii) (the best particle of the iteration just evaluated, the same for every particle).
Gbest is the best position ever evaluated in both.

Bounds: positions start uniform in [lo, hi] and velocities uniform in +/-
``init_velocity_fraction`` * (hi - lo). After each move a component beyond a wall is put on
the wall and its velocity set to 0 (an absorbing wall), so a particle can sit on a bound
without bouncing. The lower walls are raised to lo + ``positive_floor`` * (hi - lo) so that the
gains stay strictly positive (PAPER-NOTES 9). An optional velocity clamp limits each component
to ``max_velocity_fraction`` * (hi - lo). An optional stall stop ends the run when Gbest has not
improved by more than ``stall_tolerance`` (relative) for ``stall_iterations`` iterations.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ehs_common.parameters import ParameterError

PBEST_MODES = ('personal', 'iteration')


@dataclass(frozen=True)
class PsoSettings:
    """Table 2 defaults: 5 particles, 250 iterations, c1 = c2 = 2.0, w = 0.8."""

    particles: int = 5
    iterations: int = 250
    c1: float = 2.0        # cognitive (multiplies Pbest - x; Table 2 calls it social: notes 7)
    c2: float = 2.0        # social (multiplies Gbest - x)
    inertia: float = 0.8
    lower: tuple[float, ...] = (0.0, 0.0, 0.0)
    upper: tuple[float, ...] = (15000.0, 500.0, 100.0)
    pbest: str = 'personal'
    seed: int = 0
    positive_floor: float = 1e-6
    init_velocity_fraction: float = 0.1
    max_velocity_fraction: float = 0.0     # 0 = no clamp
    stall_iterations: int = 0              # 0 = never stop early
    stall_tolerance: float = 1e-9

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        reasons = []
        if self.particles < 1 or self.iterations < 1:
            reasons.append('particles and iterations must be >= 1')
        if lo.shape != hi.shape or lo.ndim != 1 or len(lo) == 0:
            reasons.append('lower and upper bounds need the same length')
        elif not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            reasons.append(f'need finite bounds with upper > lower, got {self.lower}, {self.upper}')
        if self.pbest not in PBEST_MODES:
            reasons.append(f'pbest must be one of {", ".join(PBEST_MODES)}, got {self.pbest!r}')
        for name in ('c1', 'c2', 'inertia', 'positive_floor', 'init_velocity_fraction',
                     'max_velocity_fraction', 'stall_tolerance'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                reasons.append(f'{name} must be finite and >= 0, got {v}')
        if self.seed < 0 or self.stall_iterations < 0:
            reasons.append('seed and stall_iterations must be >= 0')
        if reasons:
            raise ParameterError('; '.join(reasons))

    def walls(self) -> tuple[np.ndarray, np.ndarray]:
        """The search box: (lower, upper), the lower walls raised by ``positive_floor`` of the
        span so that the gains stay strictly positive (PAPER-NOTES 9)."""
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        return lo + self.positive_floor * (hi - lo), hi

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (lists for the bounds), for logs."""
        d = asdict(self)
        d['lower'], d['upper'] = list(self.lower), list(self.upper)
        return d


@dataclass
class Swarm:
    """The state of the swarm between iterations (all arrays particles x dimensions)."""

    x: np.ndarray
    v: np.ndarray
    pbest_x: np.ndarray
    pbest_f: np.ndarray
    gbest_x: np.ndarray
    gbest_f: float = math.inf
    iteration: int = 0
    best_history: list[float] = field(default_factory=list)


class ParticleSwarm:
    """Ask/tell PSO: ``ask()`` gives this iteration's positions, ``tell(f)`` moves the swarm."""

    def __init__(self, settings: PsoSettings) -> None:
        self.settings = s = settings
        self.rng = np.random.Generator(np.random.PCG64(s.seed))
        self.lo, self.hi = s.walls()
        self.span = span = np.asarray(s.upper, float) - np.asarray(s.lower, float)
        n, d = s.particles, len(span)
        x = self.lo + self.rng.random((n, d)) * (self.hi - self.lo)
        v = (2.0 * self.rng.random((n, d)) - 1.0) * s.init_velocity_fraction * span
        self.swarm = Swarm(x=x, v=v, pbest_x=x.copy(), pbest_f=np.full(n, math.inf),
                           gbest_x=x[0].copy())

    @property
    def done(self) -> bool:
        """All iterations evaluated, or stalled."""
        s = self.settings
        if self.swarm.iteration >= s.iterations:
            return True
        h = self.swarm.best_history
        if s.stall_iterations and len(h) > s.stall_iterations:
            old, new = h[-1 - s.stall_iterations], h[-1]
            if old - new <= s.stall_tolerance * max(abs(old), 1e-300):
                return True
        return False

    @property
    def iteration(self) -> int:
        """Iterations told so far."""
        return self.swarm.iteration

    def close(self) -> None:
        """Nothing held (the optimisers' interface, :mod:`ehs_pso_tuner.optimizers`)."""

    def ask(self) -> np.ndarray:
        """Positions to evaluate in this iteration (a copy, particles x dimensions)."""
        return self.swarm.x.copy()

    def tell(self, fitness: np.ndarray | list[float]) -> None:
        """Fitness of every particle of this iteration (finite numbers), then move the swarm."""
        f = np.asarray(fitness, dtype=float)
        sw, s = self.swarm, self.settings
        if f.shape != (s.particles,) or not np.all(np.isfinite(f)):
            raise ValueError(f'need {s.particles} finite fitness values, got {fitness!r}')
        better = f < sw.pbest_f
        sw.pbest_x[better] = sw.x[better]
        sw.pbest_f[better] = f[better]
        i_best = int(np.argmin(f))
        if f[i_best] < sw.gbest_f:
            sw.gbest_f = float(f[i_best])
            sw.gbest_x = sw.x[i_best].copy()
        sw.best_history.append(sw.gbest_f)
        if s.pbest == 'personal':
            pbest = sw.pbest_x
        else:  # the paper: the best particle of this iteration, for every particle
            pbest = np.broadcast_to(sw.x[i_best], sw.x.shape)
        r1 = self.rng.random(sw.x.shape)
        r2 = self.rng.random(sw.x.shape)
        v = s.inertia * sw.v + s.c1 * r1 * (pbest - sw.x) + s.c2 * r2 * (sw.gbest_x - sw.x)
        if s.max_velocity_fraction > 0:
            vmax = s.max_velocity_fraction * self.span
            v = np.clip(v, -vmax, vmax)
        x = sw.x + v
        low, high = x < self.lo, x > self.hi
        x = np.clip(x, self.lo, self.hi)
        v[low | high] = 0.0
        sw.x, sw.v = x, v
        sw.iteration += 1

    @property
    def best(self) -> tuple[np.ndarray, float]:
        """(Gbest position, its fitness)."""
        return self.swarm.gbest_x.copy(), self.swarm.gbest_f


def minimise(f: Callable[[np.ndarray], float],
             settings: PsoSettings) -> tuple[np.ndarray, float, ParticleSwarm]:
    """Run the whole swarm on a plain function of one position (for tests and the twin)."""
    pso = ParticleSwarm(settings)
    while not pso.done:
        pso.tell([f(x) for x in pso.ask()])
    x, fx = pso.best
    return x, fx, pso

"""The session's optimisers behind one ask/tell interface. Pure numpy/scipy/cma, no rclpy.

- ``pso``: the paper's particle swarm (:mod:`ehs_pso_tuner.pso`), the default;
- ``cma``: CMA-ES from Hansen's ``cma`` package (ask/tell natively; bounds by its
  BoundTransform), searching the unit cube of the gain bounds from its centre with a step of
  0.3;
- ``de``: scipy's ``differential_evolution`` (rand1bin, dithered mutation 0.5-1,
  recombination 0.7, a seeded Latin-hypercube initial population, no polishing), whose
  population is evaluated through its ``workers`` map hook: the solver runs in a thread that
  hands each population over and waits for its fitnesses, so the session drives it like the
  others. scipy has no ask/tell for it; the adapter is the ~30 lines below, not a second DE.

All three take their budget and bounds from :class:`PsoSettings` (``particles`` candidates per
iteration, ``iterations`` iterations, ``lower``/``upper``, ``seed``), so equal settings are
equal budgets. Each is deterministic for its seed: a session resumes by replaying its log
through a fresh optimiser, which must ask for exactly the logged candidates again.
"""
from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable, Iterable
from typing import Any, Protocol, TypeVar

import numpy as np

from ehs_common.parameters import ParameterError
from ehs_pso_tuner.pso import ParticleSwarm, PsoSettings

OPTIMIZERS = ('pso', 'cma', 'de')
T = TypeVar('T')


class AskTell(Protocol):
    """What a session needs from an optimiser."""

    settings: PsoSettings

    @property
    def iteration(self) -> int:
        """Iterations told so far."""
        ...

    @property
    def done(self) -> bool:
        """The budget is spent (or the optimiser has nothing more to ask)."""
        ...

    def ask(self) -> np.ndarray:
        """This iteration's candidates (``particles`` x dimensions, in the gains' units)."""
        ...

    def tell(self, fitness: np.ndarray | list[float]) -> None:
        """Their fitnesses, in the order asked."""
        ...

    @property
    def best(self) -> tuple[np.ndarray, float]:
        """The best candidate evaluated, and its fitness."""
        ...

    def close(self) -> None:
        """Release what it holds (a solver thread)."""
        ...


class _Bounded:
    """Bounds as the PSO has them (the lower walls raised to keep gains positive), the unit
    cube's map onto them, and the best candidate told so far."""

    def __init__(self, settings: PsoSettings) -> None:
        self.settings = s = settings
        self.lo, self.hi = s.walls()
        self._best_x, self._best_f = np.full(len(self.lo), math.nan), math.inf
        self._iteration = 0

    def _from_unit(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(np.clip(self.lo + u * (self.hi - self.lo), self.lo, self.hi))

    def _checked(self, fitness: np.ndarray | list[float], asked: np.ndarray) -> np.ndarray:
        f = np.asarray(fitness, dtype=float)
        if f.shape != (len(asked),) or not np.all(np.isfinite(f)):
            raise ValueError(f'need {len(asked)} finite fitness values, got {fitness!r}')
        i = int(np.argmin(f))
        if f[i] < self._best_f:
            self._best_f, self._best_x = float(f[i]), asked[i].copy()
        self._iteration += 1
        return f

    @property
    def iteration(self) -> int:
        return self._iteration

    @property
    def best(self) -> tuple[np.ndarray, float]:
        return self._best_x.copy(), self._best_f

    def close(self) -> None:
        """Nothing held."""


class CmaEs(_Bounded):
    """CMA-ES (``cma.CMAEvolutionStrategy``) on the unit cube of the bounds."""

    def __init__(self, settings: PsoSettings) -> None:
        import cma
        super().__init__(settings)
        d = len(self.lo)
        # cma draws from numpy's global generator (seeded by its 'seed' option; 0 would mean
        # the clock): it gets a state of its own, swapped in around every call.
        outside = np.random.get_state()
        try:
            self._es = cma.CMAEvolutionStrategy(np.full(d, 0.5), 0.3, {
                'bounds': [0.0, 1.0], 'popsize': settings.particles, 'seed': settings.seed + 1,
                'verbose': -9, 'tolfun': 0.0, 'tolx': 0.0, 'tolflatfitness': 10**9})
            self._state = np.random.get_state()
        finally:
            np.random.set_state(outside)
        self._asked: list[np.ndarray] | None = None

    def _own_rng(self, call: Callable[[], T]) -> T:
        outside = np.random.get_state()
        np.random.set_state(self._state)
        try:
            return call()
        finally:
            self._state = np.random.get_state()
            np.random.set_state(outside)

    @property
    def done(self) -> bool:
        return self.iteration >= self.settings.iterations

    def ask(self) -> np.ndarray:
        if self._asked is None:
            self._asked = self._own_rng(self._es.ask)
        return self._from_unit(np.array(self._asked))

    def tell(self, fitness: np.ndarray | list[float]) -> None:
        asked = self.ask()
        f = self._checked(fitness, asked)
        solutions = self._asked
        self._own_rng(lambda: self._es.tell(solutions, list(f)))
        self._asked = None


class _Stop(Exception):
    """Ends the solver thread of a session that stopped early."""


class DifferentialEvolution(_Bounded):
    """scipy's differential evolution, driven population by population (module docstring)."""

    def __init__(self, settings: PsoSettings) -> None:
        super().__init__(settings)
        if settings.particles < 5:
            raise ParameterError('differential evolution needs particles >= 5 (scipy)')
        self._asks: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=1)
        self._tells: queue.Queue[list[float] | None] = queue.Queue(maxsize=1)
        self._asked: np.ndarray | None = None
        self._exhausted = False  # the solver returned: nothing more to ask
        self._thread = threading.Thread(target=self._solve, name='differential-evolution',
                                        daemon=True)
        self._thread.start()

    def _solve(self) -> None:
        from scipy.optimize import differential_evolution
        from scipy.stats import qmc
        s = self.settings
        d = len(self.lo)
        init = qmc.scale(qmc.LatinHypercube(d=d, seed=s.seed).random(s.particles),
                         self.lo, self.hi)
        try:
            # tol = atol = -1: never stop on convergence (equal budgets); the initial
            # population is one iteration, each generation one more.
            differential_evolution(
                lambda x: 0.0, list(zip(self.lo, self.hi, strict=True)), init=init,
                maxiter=max(s.iterations - 1, 0), polish=False, seed=s.seed, tol=-1.0,
                atol=-1.0, updating='deferred', workers=self._map)
        except _Stop:
            return
        self._asks.put(None)  # the session has told every population: the queue is empty

    def _map(self, _func: Callable[[Any], float], population: Iterable[Any]) -> list[float]:
        self._asks.put(np.array(list(population), dtype=float))
        told = self._tells.get()
        if told is None:
            raise _Stop
        return told

    def _next(self) -> None:
        """Wait for the solver's next population (or its end) unless one is pending."""
        if self._asked is None and not self._exhausted:
            got = self._asks.get()
            if got is None:
                self._exhausted = True
            else:
                self._asked = got

    @property
    def done(self) -> bool:
        if self.iteration >= self.settings.iterations:
            return True
        self._next()
        return self._asked is None

    def ask(self) -> np.ndarray:
        self._next()
        if self._asked is None:
            raise RuntimeError('differential evolution has finished')
        return self._asked.copy()

    def tell(self, fitness: np.ndarray | list[float]) -> None:
        asked = self.ask()
        f = self._checked(fitness, asked)
        self._asked = None
        self._tells.put([float(v) for v in f])

    def close(self) -> None:
        """Stop the solver thread if it still waits for fitnesses."""
        if self._thread.is_alive():
            self._tells.put(None)
            self._thread.join(5.0)


def make_optimizer(name: str, settings: PsoSettings) -> AskTell:
    """The optimiser ``name`` (one of :data:`OPTIMIZERS`) with ``settings``' budget and seed."""
    if name == 'pso':
        return ParticleSwarm(settings)
    if name == 'cma':
        return CmaEs(settings)
    if name == 'de':
        return DifferentialEvolution(settings)
    raise ParameterError(f'optimizer must be one of {", ".join(OPTIMIZERS)}, got {name!r}')

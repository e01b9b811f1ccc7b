"""The session's optimisers (PSO, CMA-ES, differential evolution) behind one ask/tell
interface: each finds an optimum inside the bounds, is deterministic for its seed, and a
session stopped at any evaluation resumes to exactly the uninterrupted result. No ROS."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from ehs_common.parameters import ParameterError
from ehs_episodes.episode import EpisodeSpec
from ehs_pso_tuner.optimizers import OPTIMIZERS, make_optimizer
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import LOG_FILE, Candidate, Outcome, read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

OPTIMUM = np.array([3000.0, 200.0, 50.0])  # inside Table 2's bounds
SCALE = np.array([15000.0, 500.0, 100.0])


def bowl(x: np.ndarray) -> float:
    """A smooth cost with its minimum (0) at OPTIMUM."""
    return float(np.sum(((np.asarray(x) - OPTIMUM) / SCALE) ** 2))


def run(name: str, settings: PsoSettings,
        between: Callable[[], None] = lambda: None) -> tuple[np.ndarray, float, np.ndarray]:
    opt = make_optimizer(name, settings)
    asked = []
    try:
        while not opt.done:
            x = opt.ask()
            asked.append(x)
            between()
            opt.tell([bowl(v) for v in x])
    finally:
        opt.close()
    best, f = opt.best
    assert opt.iteration == settings.iterations
    return best, f, np.array(asked)


@pytest.mark.parametrize('name', OPTIMIZERS)
def test_each_optimiser_finds_an_optimum_inside_the_bounds(name: str) -> None:
    settings = PsoSettings(particles=6, iterations=40, seed=1)
    best, f, asked = run(name, settings)
    assert asked.shape == (40, 6, 3)
    lo, hi = np.array(settings.lower), np.array(settings.upper)
    assert np.all(asked >= lo) and np.all(asked <= hi) and np.all(asked > 0)
    assert f < 5e-3, (name, best, f)  # within ~7 % of each span of the optimum
    assert f == min(bowl(x) for x in asked.reshape(-1, 3))


@pytest.mark.parametrize('name', OPTIMIZERS)
def test_the_seed_decides_the_run_and_nothing_else_does(name: str) -> None:
    settings = PsoSettings(particles=5, iterations=6, seed=3)
    _, _, first = run(name, settings)
    # numpy's global generator drawn from between the calls (cma uses it internally: it
    # gets a state of its own), and threads of other runs: the same candidates.
    _, _, again = run(name, settings, between=lambda: np.random.random(7))
    np.testing.assert_array_equal(first, again)
    _, _, other = run(name, PsoSettings(particles=5, iterations=6, seed=4))
    assert not np.array_equal(first, other)


class _BowlEvaluator:
    """Scores candidates with :func:`bowl`; stops the session after ``stop_after`` of them
    (as a killed tuner stops: the evaluations logged so far are all there is)."""

    def __init__(self, stop_after: int | None) -> None:
        self.left = stop_after

    def evaluate(self, candidates: list[Candidate], session: Path,
                 done: Callable[[Candidate, Outcome], None]) -> None:
        for c in candidates:
            if self.left is not None:
                if self.left == 0:
                    raise KeyboardInterrupt
                self.left -= 1
            done(c, Outcome(bowl(np.array(c.gains))))

    def close(self) -> None:
        """Nothing held."""


@pytest.mark.parametrize('name', OPTIMIZERS)
def test_a_session_stopped_anywhere_resumes_to_the_uninterrupted_result(
        name: str, tmp_path: Path) -> None:
    settings = TuningSettings(episode=EpisodeSpec(duration_s=0.01), optimizer=name,
                              pso=PsoSettings(particles=5, iterations=6, seed=2),
                              backend=BackendOptions(kind='twin'))
    whole = run_session(tmp_path / 'whole', settings, lambda _s: _BowlEvaluator(None))
    reference = [(e.gains, e.fitness) for e in read_log(tmp_path / 'whole')]
    assert len(reference) == 30
    for stop in (3, 5, 17):  # mid-iteration, at an iteration's end, later
        session = tmp_path / f'stopped-{stop}'
        with pytest.raises(KeyboardInterrupt):
            run_session(session, settings, lambda _s, n=stop: _BowlEvaluator(n))
        assert len(read_log(session)) == stop
        again = run_session(session, settings, lambda _s: _BowlEvaluator(None), resume=True)
        assert [(e.gains, e.fitness) for e in read_log(session)] == reference
        assert (again.best_gains, again.best_fitness) == (whole.best_gains, whole.best_fitness)
        assert again.new_evaluations == 30 - stop
    saved = json.loads((tmp_path / 'whole' / 'settings.json').read_text())
    assert saved['optimizer'] == name
    assert TuningSettings.from_json(saved) == settings


def test_a_log_from_another_optimiser_is_refused(tmp_path: Path) -> None:
    settings = TuningSettings(episode=EpisodeSpec(duration_s=0.01), optimizer='cma',
                              pso=PsoSettings(particles=5, iterations=3, seed=2),
                              backend=BackendOptions(kind='twin'))
    run_session(tmp_path / 's', settings, lambda _s: _BowlEvaluator(None))
    path = tmp_path / 's' / 'settings.json'
    saved = json.loads(path.read_text())
    saved['optimizer'] = 'de'
    path.write_text(json.dumps(saved))
    from ehs_pso_tuner.session_settings import SessionError
    with pytest.raises(SessionError, match='does not match the optimiser at iteration 0'):
        run_session(tmp_path / 's', settings, lambda _s: _BowlEvaluator(None), resume=True)
    assert (tmp_path / 's' / LOG_FILE).exists()


def test_unknown_optimisers_and_small_de_populations_are_refused() -> None:
    with pytest.raises(ParameterError, match='optimizer must be one of pso, cma, de'):
        TuningSettings(optimizer='bfgs')
    with pytest.raises(ParameterError, match='particles >= 5'):
        TuningSettings(optimizer='de', pso=PsoSettings(particles=4))


@pytest.mark.parametrize('name', ['cma', 'de'])
def test_the_best_is_the_best_ever_told_and_the_unit_cube_spans_the_bounds(name: str) -> None:
    """A worse population after a good one leaves the best where it was; the search space's
    corners and centre map onto the bounds' (CMA-ES and DE search the unit cube)."""
    s = PsoSettings(particles=5, iterations=4, seed=2, lower=(10.0, 1.0, 1.0),
                    upper=(9000.0, 400.0, 90.0))
    opt = make_optimizer(name, s)
    try:
        first = opt.ask()
        opt.tell([1.0 + i for i in range(len(first))])
        opt.ask()
        opt.tell([50.0] * s.particles)
        best, f = opt.best
        assert f == 1.0 and np.array_equal(best, first[0])
        lo, hi = opt.lo, opt.hi  # type: ignore[attr-defined]
        for u, want in ((0.0, lo), (1.0, hi), (0.5, (lo + hi) / 2)):
            np.testing.assert_allclose(opt._from_unit(np.full(3, u)), want, rtol=1e-12)  # type: ignore[attr-defined]
    finally:
        opt.close()

"""The PSO on its own, against functions with known minima (3-D, fixed seeds)."""
from __future__ import annotations

import numpy as np
import pytest

from ehs_common.parameters import ParameterError
from ehs_pso_tuner.pso import ParticleSwarm, PsoSettings, minimise


def sphere(x: np.ndarray) -> float:
    return float(np.sum((x - 1.0) ** 2))          # minimum 0 at (1, 1, 1)


def rosenbrock(x: np.ndarray) -> float:
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2))  # 0 at ones


def rastrigin(x: np.ndarray) -> float:
    z = x - 0.5                                   # shifted so the optimum is off the centre
    return float(10.0 * len(z) + np.sum(z * z - 10.0 * np.cos(2 * np.pi * z)))


BOUNDS = dict(lower=(-5.0, -5.0, -5.0), upper=(5.0, 5.0, 5.0), positive_floor=0.0)


@pytest.mark.parametrize('pbest', ['personal', 'iteration'])
def test_sphere(pbest: str) -> None:
    s = PsoSettings(particles=10, iterations=200, inertia=0.7, c1=1.5, c2=1.5, pbest=pbest,
                    seed=1, **BOUNDS)
    x, fx, _ = minimise(sphere, s)
    assert fx < 1e-6 and np.allclose(x, 1.0, atol=2e-3)


def test_rosenbrock() -> None:
    s = PsoSettings(particles=30, iterations=1000, inertia=0.72, c1=1.49, c2=1.49, seed=2,
                    **BOUNDS)
    x, fx, _ = minimise(rosenbrock, s)
    assert fx < 1e-3 and np.allclose(x, 1.0, atol=0.05)


def test_rastrigin_reaches_the_global_basin() -> None:
    s = PsoSettings(particles=30, iterations=300, inertia=0.72, c1=1.49, c2=1.49, seed=3,
                    **BOUNDS)
    x, fx, _ = minimise(rastrigin, s)
    assert fx < 1e-4 and np.allclose(x, 0.5, atol=1e-3)


def test_table2_defaults_stay_in_bounds_and_positive() -> None:
    s = PsoSettings(iterations=60, seed=4)
    assert (s.particles, s.iterations, s.c1, s.c2, s.inertia) == (5, 60, 2.0, 2.0, 0.8)
    pso = ParticleSwarm(s)
    hi = np.array(s.upper)
    while not pso.done:
        x = pso.ask()
        assert np.all(x > 0) and np.all(x <= hi)
        pso.tell([float(np.sum(((xi - 0.9 * hi) / hi) ** 2)) for xi in x])
    xb, _ = pso.best
    assert np.allclose(xb, 0.9 * hi, rtol=0.05)


def test_same_seed_same_run_and_pbest_modes_differ() -> None:
    def run(seed: int, pbest: str) -> np.ndarray:
        return minimise(rastrigin, PsoSettings(particles=5, iterations=30, seed=seed,
                                               pbest=pbest, **BOUNDS))[2].swarm.x
    assert np.array_equal(run(7, 'personal'), run(7, 'personal'))
    assert not np.array_equal(run(7, 'personal'), run(8, 'personal'))
    assert not np.array_equal(run(7, 'personal'), run(7, 'iteration'))


def test_walls_absorb_and_velocity_clamp() -> None:
    s = PsoSettings(particles=4, iterations=20, seed=5, max_velocity_fraction=0.05, **BOUNDS)
    pso = ParticleSwarm(s)
    while not pso.done:
        before = pso.ask()
        pso.tell([-float(xi[0]) for xi in before])   # pushes every particle to x0 = +5
        step = np.abs(pso.swarm.x - before)
        assert np.all(step <= 0.05 * 10.0 + 1e-12)
        on_wall = pso.swarm.x[:, 0] == 5.0
        assert np.all(pso.swarm.v[on_wall, 0] == 0.0)
    assert pso.best[0][0] == 5.0


def test_stall_stop() -> None:
    s = PsoSettings(particles=3, iterations=500, seed=6, stall_iterations=10, **BOUNDS)
    pso = ParticleSwarm(s)
    while not pso.done:
        pso.tell([1.0] * 3)                             # nothing ever improves
    assert pso.swarm.iteration == 11
    # No tolerance: an improvement of exactly nothing is still a stall.
    exact = ParticleSwarm(PsoSettings(particles=3, iterations=500, seed=6, stall_iterations=10,
                                      stall_tolerance=0.0, **BOUNDS))
    while not exact.done:
        exact.tell([1.0] * 3)
    assert exact.swarm.iteration == 11


@pytest.mark.parametrize('bad', [dict(particles=0), dict(pbest='global'), dict(inertia=-1.0),
                                 dict(lower=(0, 0, 5), upper=(1, 1, 1))])
def test_bad_settings_are_refused(bad: dict) -> None:
    with pytest.raises(ParameterError):
        PsoSettings(**bad)


def test_tell_refuses_non_finite() -> None:
    pso = ParticleSwarm(PsoSettings(particles=2, **BOUNDS))
    with pytest.raises(ValueError):
        pso.tell([1.0, float('nan')])

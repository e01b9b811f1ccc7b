"""Twin benchmark: wall time against simulated time for one episode at a 1 ms period.

Prints the real-time factor of whole episodes and what one sample costs in each part of the
core, all measured in this run. Run: ./ehs bench twin_rtf [--episodes N] [--duration S]
"""
from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

from ehs_common.model import ReducedModel
from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_controller.backstepping import BacksteppingController, Gains, Reference
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.twin import run_twin
from ehs_observer.measured import MeasuredStates
from ehs_plant_sim.simulator import PlantSimulator


def per_call_us(fn: Callable[[], object], n: int = 20000) -> float:
    """Mean cost of one call [us]."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=20)
    ap.add_argument('--duration', type=float, default=2.0)
    a = ap.parse_args()
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=a.duration, noise=True)
    run_twin(EpisodeSpec(duration_s=0.01))  # numba compile / cache load
    walls = []
    for seed in range(a.episodes):
        t0 = time.perf_counter()
        run_twin(EpisodeSpec(gains=spec.gains, duration_s=a.duration, seed=seed))
        walls.append(time.perf_counter() - t0)
    med = statistics.median(walls)
    print(f'twin, {a.episodes} episodes of {a.duration:g} s at 1 ms ({spec.samples} samples):')
    print(f'  median wall {med * 1e3:.1f} ms, min {min(walls) * 1e3:.1f} ms  ->  '
          f'{a.duration / med:.0f}x faster than real time (target >= 100x)')
    p = PlantParameters()
    s = SimulationSettings()
    plant = PlantSimulator(p, s)
    plant.reset(0.0)
    obs = MeasuredStates(p, s.period_s)
    law = BacksteppingController(ReducedModel.from_parameters(p), spec.gains)
    ref = ReferenceSignal.parse('step:1000')
    parts = {
        f'plant.advance ({s.substeps()} RK4 steps, numba)': lambda: plant.advance(0.0),
        'plant.measure (noise)': plant.measure,
        'observer.update': lambda: obs.update(1.0, 1e6, 1e6),
        'reference.at': lambda: ref.at(0.5),
        'controller.compute (eq 12)': lambda: law.compute(990.0, 10.0, 995.0, Reference(1e3)),
    }
    print(f'  per sample: {med / spec.samples * 1e6:.2f} us in all, of which')
    total = 0.0
    for name, fn in parts.items():
        us = per_call_us(fn)
        total += us
        print(f'    {name:42s} {us:6.2f} us')
    print(f'    {"loop bookkeeping (rows, tuples, calls)":42s} '
          f'{med / spec.samples * 1e6 - total:6.2f} us')
    print('  the limit is interpreted Python: each part is a handful of float operations, and '
          'the call overhead is as large as the arithmetic.')


if __name__ == '__main__':
    main()

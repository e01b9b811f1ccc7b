"""Twin benchmark: wall time against simulated time for one episode at a 1 ms period.

Prints the real-time factor of whole episodes in the per-sample twin and in the batched twin
(one core, then every core), and what one sample costs in each part of the core, all measured
in this run, for the paper and the rig plant.
Run: ./ehs bench twin_rtf [--episodes N] [--batch N] [--repeats N] [--duration S]
[--plant paper,rig]
"""
from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numba

from ehs_common.model import ReducedModel
from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_controller.backstepping import BacksteppingController, Gains, Reference
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch
from ehs_observer.measured import MeasuredStates
from ehs_plant_sim.rig_effects import profile_defaults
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
    ap.add_argument('--batch', type=int, default=64, help='episodes in each batched run')
    ap.add_argument('--repeats', type=int, default=5, help='batched runs timed (median)')
    ap.add_argument('--duration', type=float, default=2.0)
    ap.add_argument('--plant', default='paper,rig',
                    help='plant profiles to time, comma-separated (default both, in one run)')
    a = ap.parse_args()
    gains = Gains(2000.0, 500.0, 100.0)
    spec = EpisodeSpec(gains=gains, duration_s=a.duration, noise=True)
    run_twin(EpisodeSpec(duration_s=0.01))  # numba compile / cache load
    run_twin_batch([BatchEpisode(EpisodeSpec(duration_s=0.01))])
    p = PlantParameters()
    print(f'twin, {a.episodes} episodes of {a.duration:g} s at 1 ms ({spec.samples} samples), '
          'measured states:')
    medians = {}
    for plant_name in a.plant.split(','):
        records = GraphRecords.for_graph(GraphOptions(plant=plant_name))
        walls = []
        for seed in range(a.episodes):
            t0 = time.perf_counter()
            run_twin(EpisodeSpec(gains=gains, duration_s=a.duration, seed=seed), records)
            walls.append(time.perf_counter() - t0)
        med = medians[plant_name] = statistics.median(walls)
        print(f'  {plant_name:5s} plant: median wall {med * 1e3:.1f} ms, min '
              f'{min(walls) * 1e3:.1f} ms  ->  {a.duration / med:.0f}x faster than real time '
              '(target >= 100x)')
        batch = [BatchEpisode(EpisodeSpec(gains=Gains(2000.0 + i, 500.0, 100.0),
                                          duration_s=a.duration, seed=i), records)
                 for i in range(a.batch)]
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(threads)
            batch_walls = []
            for _ in range(a.repeats):  # (a batch takes ~0.1 s: one VM stall would skew one)
                t0 = time.perf_counter()
                run_twin_batch(batch)
                batch_walls.append((time.perf_counter() - t0) / a.batch)
            per = statistics.median(batch_walls)  # wall per episode [s]
            print(f'        batched, {a.batch} episodes on {threads} thread(s), median of '
                  f'{a.repeats}: {per * 1e3:.2f} ms wall (min {min(batch_walls) * 1e3:.2f}), '
                  f'{per * threads * 1e3:.2f} ms of a core an episode '
                  f' ->  {a.duration / (per * threads):.0f}x real time a core, '
                  f'{a.duration / per:.0f}x in all, {med / per:.1f}x the per-sample twin '
                  '(target: <= 2 ms of a core, >= 1000x)')
    s = SimulationSettings()
    obs = MeasuredStates(p, s.period_s)
    law = BacksteppingController(ReducedModel.from_parameters(p), gains)
    ref = ReferenceSignal.parse('step:1000')
    parts: dict[str, Callable[[], object]] = {}
    for plant_name in medians:
        sim_settings, effects = profile_defaults(plant_name)
        plant = PlantSimulator(p, sim_settings, effects)
        plant.reset(0.0)
        parts[f'{plant_name}: plant.advance ({sim_settings.substeps()} RK4 steps, numba)'] = \
            lambda plant=plant: plant.advance(0.0)
        parts[f'{plant_name}: plant.measure (noise, sensors)'] = plant.measure
    parts.update({
        'observer.update': lambda: obs.update(1.0, 1e6, 1e6),
        'reference.at': lambda: ref.at(0.5),
        'controller.compute (eq 12)': lambda: law.compute(990.0, 10.0, 995.0, Reference(1e3)),
    })
    print('  per sample, by part:')
    for name, fn in parts.items():
        print(f'    {name:48s} {per_call_us(fn):6.2f} us')
    for plant_name, med in medians.items():
        print(f'  {plant_name}: {med / spec.samples * 1e6:.2f} us a sample in all')
    print('  the limit is interpreted Python: each part is a handful of float operations, and '
          'the call overhead is as large as the arithmetic.')


if __name__ == '__main__':
    main()

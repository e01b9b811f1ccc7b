"""Optimisers at equal budgets: the best fitness each reaches after 100, 300 and 1250 episodes.

For every plant (paper, rig), optimiser (pso, cma, de) and seed, one twin session of 5
candidates per iteration for 250 iterations (Kalman mode unless ``--mode``, Table 2 bounds,
2 s step episodes: the paper's set-up); the best after the first 100 and 300 evaluations is
read from its log (each optimiser's run to 100 is the prefix of its run to 1250: same seed,
same candidates).
Prints the median and worst over the seeds per budget as the table of docs/tuning.md. With
``--robust RULE`` every candidate is scored over ``--draws`` plant draws (+/- ``--spread`` on
bulk modulus and flow gain) x 2 noise seeds, in the batched twin.
Run: ./ehs bench optimizers [--seeds 0,1,2,3,4] [--plants paper,rig] [--jobs 2] [--mode eso]
[--robust cvar:0.25 --draws 2 --spread 0.1]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numba
import numpy as np

from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.optimizers import OPTIMIZERS
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

BUDGETS = (100, 300, 1250)


def one(plant: str, optimizer: str, seed: int, where: str, robust: RobustSettings,
        threads: int, mode: str = 'kalman') -> tuple[str, str, int, list[float], list[float],
                                                    float]:
    """Best fitness after each budget, the best gains, and the wall time of one session."""
    numba.set_num_threads(threads)
    settings = TuningSettings(
        episode=EpisodeSpec(mode=mode), optimizer=optimizer, robust=robust,
        pso=PsoSettings(particles=5, iterations=max(BUDGETS) // 5, seed=seed),
        backend=BackendOptions(kind='twin', graph=GraphOptions(plant=plant)))
    session = Path(where) / f'{plant}-{optimizer}-{seed}'
    t0 = time.perf_counter()
    r = run_session(session, settings, TwinEvaluator)
    f = np.minimum.accumulate([e.fitness for e in read_log(session)])
    return (plant, optimizer, seed, [float(f[b - 1]) for b in BUDGETS], list(r.best_gains),
            time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', default='0,1,2,3,4')
    ap.add_argument('--plants', default='paper,rig')
    ap.add_argument('--jobs', type=int, default=2, help='sessions in parallel (processes)')
    ap.add_argument('--robust', default='', metavar='RULE', help='robust sessions (mean, '
                    'worst, cvar:ALPHA) over plant draws x 2 noise seeds')
    ap.add_argument('--draws', type=int, default=2)
    ap.add_argument('--mode', default='kalman', help='the state source (default %(default)s)')
    ap.add_argument('--spread', type=float, default=0.1)
    a = ap.parse_args()
    robust = RobustSettings(rule=a.robust, plant_draws=a.draws, vary=(
        ('bulk_modulus_pa', a.spread), ('valve_flow_gain_m3_per_s_v', a.spread)),
        seeds=(0, 1)) if a.robust else RobustSettings()
    threads = max(1, numba.config.NUMBA_NUM_THREADS // a.jobs)
    seeds = [int(s) for s in a.seeds.split(',')]
    plants = a.plants.split(',')
    runs = []
    with tempfile.TemporaryDirectory(prefix='ehs-optimizers-') as tmp, \
            ProcessPoolExecutor(a.jobs) as pool:
        futures = [pool.submit(one, p, o, s, tmp, robust, threads, a.mode) for p in plants
                   for o in OPTIMIZERS for s in seeds]
        for fut in futures:
            plant, opt, seed, best, gains, wall = fut.result()
            runs.append((plant, opt, seed, best, gains))
            print(f'{plant:5s} {opt:3s} seed {seed}: best after {BUDGETS}: '
                  + ', '.join(f'{b:.3f}' for b in best)
                  + f'  gains ({", ".join(f"{g:.5g}" for g in gains)})  {wall:.0f} s',
                  flush=True)
    print(f'\nmode {a.mode}, ' + (f'robust: {a.robust}, {a.draws} draws +/- {a.spread:g} x 2 '
                                 'seeds' if a.robust else 'nominal'))
    print('| plant | optimizer | ' + ' | '.join(f'{b} evals: median (worst)' for b in BUDGETS)
          + ' |')
    print('|---|---|' + '---:|' * len(BUDGETS))
    for plant in plants:
        for opt in OPTIMIZERS:
            rows = np.array([r[3] for r in runs if r[0] == plant and r[1] == opt])
            print(f'| {plant} | {opt} | ' + ' | '.join(
                f'{np.median(rows[:, i]):.3f} ({rows[:, i].max():.3f})'
                for i in range(len(BUDGETS))) + ' |')


if __name__ == '__main__':
    main()

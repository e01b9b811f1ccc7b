"""Speed-up of a session from serial to 1 and 2 local Dask workers, in one run.

Twin (default): a robust session (5 candidates x ``--iterations``, each over ``--seeds`` noise
seeds: the tasks Dask spreads) serially in this process, then over a local cluster of 1 and of
2 worker processes (cluster start-up timed apart from the session). ``--graph``: a nominal
session of lockstep graph episodes, serially on one graph instance here, then on 1 and 2
workers, each with a graph instance of its own (graph start-up included in every row: each
starts one). The results must be identical.
Run: ./ehs bench scaling [--iterations 6] [--seeds 4] [--graph]
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_pso_tuner.distributed import DaskEvaluator
from ehs_pso_tuner.evaluators import GraphEvaluator, TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--iterations', type=int, default=6)
    ap.add_argument('--seeds', type=int, default=4)
    ap.add_argument('--graph', action='store_true', help='graph episodes (nominal, lockstep)')
    a = ap.parse_args()
    kind = 'graph' if a.graph else 'twin'
    seeds = 1 if a.graph else a.seeds
    base = TuningSettings(episode=EpisodeSpec(mode='kalman'),
                          pso=PsoSettings(particles=5, iterations=a.iterations, seed=0),
                          backend=BackendOptions(kind=kind),
                          robust=RobustSettings(rule='mean', seeds=tuple(range(a.seeds)))
                          if not a.graph else RobustSettings())
    walls, results = {}, {}
    if a.graph:
        init_ros()
    with tempfile.TemporaryDirectory(prefix='ehs-scaling-') as tmp:
        t0 = time.perf_counter()
        results['serial'] = run_session(Path(tmp) / 'serial', base,
                                        GraphEvaluator if a.graph else TwinEvaluator)
        walls['serial'] = time.perf_counter() - t0
        for n in (1, 2):
            settings = dataclasses.replace(base, backend=BackendOptions(kind=kind, workers=n))
            t0 = time.perf_counter()
            evaluator = DaskEvaluator(settings)
            up = time.perf_counter() - t0
            # Warm each worker (imports, compiled kernels) outside the timed session.
            evaluator.client.run(lambda: __import__('ehs_pso_tuner.evaluators'))
            t0 = time.perf_counter()
            results[n] = run_session(Path(tmp) / f'w{n}', settings, lambda _s, e=evaluator: e)
            walls[n] = time.perf_counter() - t0
            print(f'{n} worker(s): cluster up in {up:.1f} s', flush=True)
    episodes = results['serial'].evaluations * seeds
    print(f'\n{episodes} {kind} episodes of 2 s (Kalman), {results["serial"].evaluations} '
          f'candidates x {seeds} seed(s):')
    for key, wall in walls.items():
        same = (results[key].best_gains, results[key].best_fitness) == (
            results['serial'].best_gains, results['serial'].best_fitness)
        print(f'  {str(key) + " worker(s)" if key != "serial" else "serial (here)":20s} '
              f'{wall:6.1f} s  speed-up over 1 worker {walls[1] / wall:4.2f}x  '
              f'same result: {same}')


if __name__ == '__main__':
    main()

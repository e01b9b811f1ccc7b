"""Tuning benchmark: episodes per minute of a 5-particle session of 2 s episodes, per backend.

The twin runs the full 5 x 250 session (target <= 30 s). The graph deployments (one process
per node; composed; one process per node with --workers 2) run --iterations iterations each
in the same run, and the time of a full 5 x 250 session is projected from their rate (a full
graph session is 20-50 minutes; `./ehs tune` runs one). Run: ./ehs bench tune_bench
[--iterations N] [--mode measured|kalman]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_episodes.graph_options import GraphOptions
from ehs_observer.sources import MODES
from ehs_pso_tuner.backends import evaluator_for
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

FULL = 5 * 250


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--iterations', type=int, default=12)
    ap.add_argument('--mode', default='measured', choices=MODES)
    a = ap.parse_args()
    base = TuningSettings(episode=EpisodeSpec(duration_s=2.0, mode=a.mode))
    with tempfile.TemporaryDirectory(prefix='ehs-tune-bench-') as tmp:
        t0 = time.perf_counter()
        r = run_session(Path(tmp) / 'twin', replace(base, backend=BackendOptions(kind='twin')),
                        TwinEvaluator)
        wall = time.perf_counter() - t0
        print(f'twin      5 x 250 of 2 s: {wall:6.1f} s wall (target <= 30 s), '
              f'{r.evaluations / wall * 60:7.0f} episodes/min, best {r.best_fitness:.3f}',
              flush=True)
        init_ros()
        short = PsoSettings(iterations=a.iterations)
        for label, settings in (
                ('separate', replace(base, pso=short)),
                ('composed', replace(base, pso=short, backend=BackendOptions(
                    graph=GraphOptions(deployment='composed')))),
                ('separate, --workers 2', replace(base, pso=short,
                                                  backend=BackendOptions(workers=2)))):
            t0 = time.perf_counter()
            r = run_session(Path(tmp) / label.replace(' ', '_'), settings,
                            evaluator_for(settings))
            wall = time.perf_counter() - t0
            rate = r.evaluations / wall * 60
            print(f'graph     {label:22s} 5 x {a.iterations}: {wall:6.1f} s wall incl. start-up,'
                  f' {rate:5.1f} episodes/min -> 5 x 250 in about {FULL / rate:5.1f} min '
                  f'(targets: separate <= 37.5, composed <= 10)', flush=True)


if __name__ == '__main__':
    main()

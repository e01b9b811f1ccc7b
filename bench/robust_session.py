"""A whole robust tuning session in the batched twin: 5 x 250 candidates x 16 scenarios.

The scenarios: 4 plant draws (+/- 20 % on bulk modulus and flow gain) x 2 noise seeds x 2
references (step, square), CVaR 0.25; 20 000 two-second episodes at 1 ms. Prints the session's
wall time (target <= 60 s on this 2-core machine) and, measured in the same run, what the
per-sample twin takes for one candidate's 16 scenarios, extrapolated to the session.
Run: ./ehs bench robust_session [--plant paper|rig] [--mode kalman|measured]
[--iterations 250] [--particles 5]
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.twin import run_twin
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--plant', default='paper', choices=('paper', 'rig'))
    ap.add_argument('--mode', default='kalman', choices=('measured', 'kalman'))
    ap.add_argument('--iterations', type=int, default=250)
    ap.add_argument('--particles', type=int, default=5)
    a = ap.parse_args()
    robust = RobustSettings(rule='cvar:0.25', plant_draws=4,
                            vary=(('bulk_modulus_pa', 0.2), ('valve_flow_gain_m3_per_s_v', 0.2)),
                            seeds=(0, 1), references=('step:1000', 'square:200:1000:1'))
    settings = TuningSettings(
        episode=EpisodeSpec(mode=a.mode), robust=robust,
        pso=PsoSettings(particles=a.particles, iterations=a.iterations, seed=0),
        backend=BackendOptions(kind='twin', graph=GraphOptions(plant=a.plant)))
    evaluator = TwinEvaluator(settings)
    scenarios = len(evaluator.scenarios)
    episodes = a.particles * a.iterations * scenarios
    # The per-sample twin on one candidate's scenarios, for the comparison.
    spec = settings.spec(Gains())
    t0 = time.perf_counter()
    for sc, records in evaluator.scenarios:
        run_twin(dataclasses.replace(spec, seed=sc.seed, reference=sc.reference), records)
    serial_s = (time.perf_counter() - t0) / scenarios
    print(f'robust session, {a.plant} plant, {a.mode}: {a.particles} x {a.iterations} '
          f'candidates x {scenarios} scenarios = {episodes} episodes of {spec.duration_s:g} s')
    with tempfile.TemporaryDirectory(prefix='ehs-robust-session-') as tmp:
        t0 = time.perf_counter()
        r = run_session(Path(tmp) / 'session', settings, TwinEvaluator)
        wall = time.perf_counter() - t0
    print(f'  batched twin: {wall:.1f} s for the session ({wall / episodes * 1e3:.2f} ms an '
          f'episode, {episodes / wall:.0f} episodes/s; target <= 60 s); best '
          f'{r.best_fitness:.3f} at {tuple(round(g, 3) for g in r.best_gains)}')
    print(f'  per-sample twin: {serial_s * 1e3:.1f} ms an episode, so ~{serial_s * episodes:.0f} '
          f's for the session ({serial_s * episodes / wall:.1f}x the batched twin)')


if __name__ == '__main__':
    main()

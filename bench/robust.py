"""What a robust objective buys: nominal against robust tuning, both judged on unseen plants.

On the rig plant (twin, ``--mode``, measured by default), one PSO session tunes on the
nominal plant and one over scenarios (``--draws`` plant draws within +/- ``--spread`` on
bulk modulus, flow gain, valve leakage and Coulomb friction, CVaR 0.25 by default), at the
same number of iterations. Both best gains then run on ``--test`` fresh draws (another draw
seed) and on the nominal plant: median and worst ITAE of each, and the wall time of each.
Run: ./ehs bench robust [--iterations 30] [--draws 8] [--test 32] [--rule cvar:0.25]
[--mode measured|kalman]
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import fitness_of, run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

VARIED = ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v', 'valve_leakage_m3_per_s_pa',
          'coulomb_friction_n')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--iterations', type=int, default=30)
    ap.add_argument('--draws', type=int, default=8)
    ap.add_argument('--test', type=int, default=32)
    ap.add_argument('--spread', type=float, default=0.3)
    ap.add_argument('--rule', default='cvar:0.25')
    ap.add_argument('--mode', default='measured', choices=('measured', 'kalman'))
    a = ap.parse_args()
    graph = GraphOptions(plant='rig')
    vary = tuple((n, a.spread) for n in VARIED)
    base = TuningSettings(episode=EpisodeSpec(mode=a.mode, derivative_cutoff_hz=50.0),
                          pso=PsoSettings(particles=5, iterations=a.iterations, seed=0),
                          backend=BackendOptions(kind='twin', graph=graph))
    robust = dataclasses.replace(base, robust=RobustSettings(
        rule=a.rule, plant_draws=a.draws, vary=vary, draw_seed=0))
    nominal_records = GraphRecords.for_graph(graph)
    unseen = RobustSettings(rule='mean', plant_draws=a.test, vary=vary, draw_seed=1).scenarios(
        nominal_records, base.episode.seed, base.episode.reference)
    rows = []
    with tempfile.TemporaryDirectory(prefix='ehs-robust-') as tmp:
        for label, settings in (('nominal', base), (f'robust {a.rule}, {a.draws} draws',
                                                    robust)):
            t0 = time.perf_counter()
            r = run_session(Path(tmp) / label.split()[0], settings, TwinEvaluator)
            wall = time.perf_counter() - t0
            spec = base.spec(Gains(*r.best_gains))
            on_nominal = fitness_of(run_twin(spec, nominal_records), base).fitness
            scores = np.array([fitness_of(run_twin(spec, sc.records(nominal_records)),
                                          base).fitness for sc in unseen])
            per_candidate = len(settings.robust.scenarios(
                nominal_records, base.episode.seed, base.episode.reference)) \
                if settings.robust.active else 1
            rows.append((label, r.best_gains, on_nominal, float(np.median(scores)),
                         float(scores.max()), int((scores >= base.penalty).sum()),
                         r.evaluations * per_candidate, wall))
            print(f'{label}: gains ({", ".join(f"{g:.5g}" for g in r.best_gains)}), '
                  f'{r.evaluations} evaluations in {wall:.0f} s', flush=True)
    print(f'\n| tuned on | gains | ITAE nominal | ITAE on {a.test} unseen draws: median | '
          'worst | failed | episodes | wall |')
    print('|---|---|---:|---:|---:|---:|---:|---:|')
    for label, g, nom, med, worst, failed, n, wall in rows:
        print(f'| {label} | {g[0]:.0f}, {g[1]:.1f}, {g[2]:.1f} | {nom:.2f} | {med:.2f} | '
              f'{worst:.4g} | {failed} | {n} | {wall:.0f} s |')


if __name__ == '__main__':
    main()

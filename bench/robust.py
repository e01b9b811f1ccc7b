"""What a robust objective and a state source buy, judged on rigs the tuning never saw.

On the rig plant (twin), for each state source (measured + a 50 Hz filter on x2, Kalman
q = 0.01 V, Kalman q = 0.1 V, the extended-state observer), one PSO session tunes on the
nominal plant and one over scenarios (``--draws`` plant draws within +/- ``--spread`` on bulk
modulus, flow gain, valve leakage and Coulomb friction, ``--rule``), at the same number of
iterations. Each best gain set then runs on the same ``--test`` unseen draws (draw seed 1,
+/- ``--test-spread``, wider than tuning's) and on the nominal plant: completed of the
unseen, median and worst ITAE, and the wall time of each session.
Run: ./ehs bench robust [--iterations 30] [--draws 8] [--test 32]
[--rule failures-then-cvar:0.25] [--only eso,...]
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import fitness_of, run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

VARIED = ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v', 'valve_leakage_m3_per_s_pa',
          'coulomb_friction_n')


class Source(NamedTuple):
    """A row's state source: its mode, x2's filter [Hz], the observer's parameter lines."""

    mode: str
    cutoff_hz: float = 0.0
    observer_params: str = ''


SOURCES = {
    'measured + 50 Hz': Source('measured', 50.0),
    'kalman q 0.01': Source('kalman'),
    'kalman q 0.1': Source('kalman', observer_params='process_noise_v: 0.1'),
    'eso': Source('eso'),
}


def _graph(source: Source, tmp: Path, label: str) -> GraphOptions:
    if not source.observer_params:
        return GraphOptions(plant='rig')
    path = tmp / f'{label.replace(" ", "_")}.yaml'
    path.write_text(f'/**/observer:\n  ros__parameters:\n    {source.observer_params}\n')
    return GraphOptions(plant='rig', params_file=str(path))


def _judge(settings: TuningSettings, gains: Gains, unseen: list, records: GraphRecords
           ) -> tuple[float, np.ndarray]:
    """(ITAE on the nominal plant, the fitness on each unseen draw), in one batch."""
    spec = settings.spec(gains)
    runs = run_twin_batch([BatchEpisode(spec, records),
                           *(BatchEpisode(spec, sc.records(records)) for sc in unseen)])
    scores = np.array([fitness_of(d, settings).fitness for d in runs])
    return float(scores[0]), scores[1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--iterations', type=int, default=30)
    ap.add_argument('--draws', type=int, default=8)
    ap.add_argument('--test', type=int, default=32)
    ap.add_argument('--spread', type=float, default=0.2)
    ap.add_argument('--test-spread', type=float, default=0.3)
    ap.add_argument('--rule', default='failures-then-cvar:0.25')
    ap.add_argument('--only', default='', help='comma list of rows (default: all): '
                    + ', '.join(SOURCES))
    a = ap.parse_args()
    only = [s.strip() for s in a.only.split(',') if s.strip()] or list(SOURCES)
    rows = []
    with tempfile.TemporaryDirectory(prefix='ehs-robust-') as tmp:
        for name in only:
            source = SOURCES[name]
            graph = _graph(source, Path(tmp), name)
            records = GraphRecords.for_graph(graph)
            base = TuningSettings(
                episode=EpisodeSpec(mode=source.mode, derivative_cutoff_hz=source.cutoff_hz),
                pso=PsoSettings(particles=5, iterations=a.iterations, seed=0),
                backend=BackendOptions(kind='twin', graph=graph))
            robust = dataclasses.replace(base, robust=RobustSettings(
                rule=a.rule, plant_draws=a.draws,
                vary=tuple((n, a.spread) for n in VARIED), draw_seed=0))
            unseen = RobustSettings(rule='mean', plant_draws=a.test,
                                    vary=tuple((n, a.test_spread) for n in VARIED),
                                    draw_seed=1).scenarios(records, base.episode.seed,
                                                           base.episode.reference)
            for tuned, settings in (('nominal', base), ('robust', robust)):
                t0 = time.perf_counter()
                r = run_session(Path(tmp) / f'{name}-{tuned}', settings, TwinEvaluator)
                wall = time.perf_counter() - t0
                nominal, scores = _judge(base, Gains(*r.best_gains), unseen, records)
                done = scores < base.penalty
                rows.append((name, tuned, r.best_gains, int(done.sum()),
                             float(np.median(scores[done])) if done.any() else float('nan'),
                             float(scores[done].max()) if done.any() else float('nan'),
                             nominal, wall))
                print(f'{name}, {tuned}: gains ({", ".join(f"{g:.5g}" for g in r.best_gains)})'
                      f', {done.sum()} of {a.test} completed, {wall:.0f} s', flush=True)
    print(f'\n| state source | tuned on | gains | completed of {a.test} | median ITAE | '
          'worst completed | ITAE nominal | session wall |')
    print('|---|---|---|---:|---:|---:|---:|---:|')
    for name, tuned, g, done, med, worst, nom, wall in rows:
        print(f'| {name} | {tuned} | {g[0]:.0f}, {g[1]:.1f}, {g[2]:.1f} | {done} | {med:.2f} '
              f'| {worst:.2f} | {nom:.2f} | {wall:.0f} s |')


if __name__ == '__main__':
    main()

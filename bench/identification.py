"""Identification benchmark and the table of docs/identification.md, in one run.

For each seed: a stand-in rig (ehs_identification.stand_in), a 10 s excitation on it in the
twin (bit-exact with the lockstep graph), the fit with the rig model and with the paper model
as the structure (wall time of each: the target is <= 10 s for 10 s of excitation, issue 28), the
prediction of unseen step and square episodes, and the transfer: gains tuned (PSO) on each
identified twin against gains tuned on the stand-in itself, both measured on the stand-in.
Run: ./ehs bench identification [--seeds 0,1,2] [--particles 5] [--iterations 20]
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
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_identification import recordings, stand_in
from ehs_identification.errors import NotIdentifiable
from ehs_identification.excitation import excitation_spec
from ehs_identification.fit import identify, predict
from ehs_identification.free_parameters import default_free
from ehs_identification.parameter_out import identified_sections, write_parameter_file
from ehs_plant_sim.plant_file import plant_records
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

TUNING = EpisodeSpec(mode='measured', derivative_cutoff_hz=50.0)
SHORT = {'bulk_modulus_pa': 'beta', 'valve_flow_gain_m3_per_s_v': 'Kv',
         'valve_leakage_m3_per_s_pa': 'leak', 'coulomb_friction_n': 'Fc',
         'static_friction_n': 'Fs', 'spool_natural_frequency_hz': 'f_spool',
         'viscous_damping_n_s_per_m': 'c'}
UNSEEN = ('step:1500', 'square:200:1800:1')


def tune(graph: GraphOptions, pso: PsoSettings, where: Path) -> Gains:
    """Best gains of a twin session on ``graph``'s model."""
    r = run_session(where, TuningSettings(episode=TUNING, pso=pso, backend=BackendOptions(
        kind='twin', graph=graph)), TwinEvaluator)
    return Gains(*r.best_gains)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', default='0,1,2')
    ap.add_argument('--particles', type=int, default=5)
    ap.add_argument('--iterations', type=int, default=20)
    a = ap.parse_args()
    pso = PsoSettings(particles=a.particles, iterations=a.iterations, seed=0)
    tmp = Path(tempfile.mkdtemp(prefix='ehs-id-'))
    run_twin(EpisodeSpec(duration_s=0.01))  # compile the kernels before any timing
    rows, walls = [], []
    for seed in (int(s) for s in a.seeds.split(',')):
        nominal = plant_records([], '', 'rig')
        hidden = stand_in.draw(seed, nominal)
        hidden_file = stand_in.write_file(hidden, tmp / f'hidden{seed}.yaml')
        rig = GraphOptions(params_file=str(hidden_file), plant='rig')
        truth = GraphRecords.for_graph(rig)
        spec = excitation_spec(seed=seed)
        rec = recordings.from_episode(run_twin(spec, truth), spec.period_s, f'excite{seed}')
        unseen = [recordings.from_episode(run_twin(dataclasses.replace(
            TUNING, reference=r, seed=seed + 100), truth), TUNING.period_s, r) for r in UNSEEN]
        direct = tune(rig, pso, tmp / f'direct{seed}')
        itae_direct = run_twin(dataclasses.replace(TUNING, gains=direct),
                               truth).metrics().itae_n_s2
        for structure in ('rig', 'paper'):
            free = default_free(structure)
            start = plant_records([], '', structure)
            t0 = time.perf_counter()
            try:
                res = identify([rec], start, free)
            except NotIdentifiable as exc:
                rows.append((seed, structure, f'refused: {exc}'))
                continue
            wall = time.perf_counter() - t0
            walls.append((structure, wall))
            path = write_parameter_file(tmp / f'id{seed}{structure}.yaml', identified_sections(
                res, structure, [], start), res, [rec.name])
            pred = [predict(u, res.records).nrmse['force'] for u in unseen]
            gains = tune(GraphOptions(params_file=str(path), plant=structure), pso,
                         tmp / f'twin{seed}{structure}')
            itae = run_twin(dataclasses.replace(TUNING, gains=gains), truth).metrics().itae_n_s2
            values = '; '.join(
                f'{SHORT.get(e.name, e.name)} {e.value / hidden[e.name] - 1:+.1%}'
                f'{"" if e.contains(hidden[e.name]) else " (outside its interval)"}'
                if e.name in hidden else f'{SHORT.get(e.name, e.name)} {e.value:.4g}'
                for e in res.estimates)
            rows.append((seed, structure, values, f'{pred[0]:.1%}', f'{pred[1]:.1%}',
                         f'{itae / itae_direct:.3f}', f'{wall:.1f}'))
            print(f'seed {seed} {structure}: fit {wall:.1f} s; {values}; prediction NRMSE '
                  f'{pred[0]:.1%}, {pred[1]:.1%}; transfer {itae:.4g} / {itae_direct:.4g} = '
                  f'{itae / itae_direct:.3f}', flush=True)
        print(f'seed {seed} hidden: ' + ', '.join(f'{k} {v:.4g}' for k, v in hidden.items()))
    print('\n| seed | structure | identified - hidden (each freed value) | step NRMSE | square '
          'NRMSE | transfer ratio | fit wall [s] |')
    print('|---:|---|---|---:|---:|---:|---:|')
    for row in rows:
        print('| ' + ' | '.join(str(c) for c in row) + ' |')
    for structure in ('rig', 'paper'):
        w = [x for s, x in walls if s == structure]
        if w:
            print(f'fit wall time, {structure} structure, 10 s of excitation: median '
                  f'{sorted(w)[len(w) // 2]:.1f} s over {len(w)} fits (target <= 10 s)')


if __name__ == '__main__':
    main()

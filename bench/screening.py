"""Safety trips of a rig session with and without screening on the identified twin, one run.

A stand-in rig (ehs_identification.stand_in, seed 0) as the simulator's own plant in a
lockstep graph; its twin identified from a 10 s excitation; then the same tuning session on
the rig's graph twice, without and with ``--screen``, its observer and controller holding the
identified model (as ./ehs commission sets them): the rig episodes that failed (a safety
limit, the stroke, a safe hold, the force limit), the candidates held back, the best fitness.
Run: ./ehs bench screening [--particles 5] [--iterations 10] [--mode kalman] [--seed 0]
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from ehs_common.parameter_files import dump_sections
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_identification import recordings, stand_in
from ehs_identification.excitation import excitation_spec
from ehs_identification.fit import identify
from ehs_identification.free_parameters import DEFAULT_FREE
from ehs_identification.parameter_out import (
    identified_sections,
    model_sections,
    write_parameter_file,
)
from ehs_plant_sim.plant_file import plant_records
from ehs_pso_tuner.evaluators import GraphEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import OutcomeKind, read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--particles', type=int, default=5)
    ap.add_argument('--iterations', type=int, default=10)
    ap.add_argument('--mode', default='kalman')
    ap.add_argument('--seed', type=int, default=0)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='ehs-screen-'))
    start = plant_records([], '', 'rig')
    hidden = stand_in.write_file(stand_in.draw(a.seed, start), tmp / 'hidden.yaml')
    rig = GraphOptions(plant='rig', device_params_file=str(hidden))
    spec = excitation_spec(seed=a.seed)
    rec = recordings.from_episode(run_twin(spec, GraphRecords.for_graph(rig)), spec.period_s,
                                  'excite')
    res = identify([rec], start, DEFAULT_FREE)
    sections = identified_sections(res, 'rig', [], start)
    model = write_parameter_file(tmp / 'identified.yaml', sections, res, ['excite'])
    nodes = tmp / 'nodes.yaml'
    nodes.write_text(dump_sections(model_sections(sections)))
    rig = dataclasses.replace(rig, params_file=str(nodes))
    init_ros()
    pso = PsoSettings(particles=a.particles, iterations=a.iterations, seed=a.seed)
    episode = EpisodeSpec(mode=a.mode)
    for screen in ('', str(model)):
        t0 = time.perf_counter()
        session = tmp / ('screened' if screen else 'plain')
        r = run_session(session, TuningSettings(episode=episode, pso=pso, backend=BackendOptions(
            kind='graph', graph=rig, screen_params=screen)), GraphEvaluator)
        log = read_log(session)
        held = sum(e.kind == OutcomeKind.SCREENED.value for e in log)
        trips = sum(e.kind == OutcomeKind.PENALTY.value for e in log)
        k = ', '.join(f'{v:.4g}' for v in r.best_gains)
        print(f'{"with" if screen else "without"} screening: {trips} rig episodes failed '
              f'(safety, stroke, safe hold or force limit) of {len(log) - held} run on the '
              f'rig, {held} held back; best fitness {r.best_fitness:.4g} at {k}; '
              f'{time.perf_counter() - t0:.0f} s', flush=True)


if __name__ == '__main__':
    main()

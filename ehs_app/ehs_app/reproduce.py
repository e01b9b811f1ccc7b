"""The paper's experiment end to end: tune both modes, confirm on the graph, write the report.

1. A PSO session per mode (measured, kalman) with Table 2's settings on the 1000 N step:
   in the twin by default (about 30 s each), or over the graph with ``--graph``.
2. The best gains of each mode are run again over the ROS graph (one process per node) on the
   step and on the square wave, recorded and scored from their bags; the twin-against-graph
   gap of the fitness is reported (it should be zero: the lockstep graph is deterministic).
3. A report per session (the paper's Figs 5-10) and one page that puts both beside Table 3.
"""
from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from ehs_app.report import PAPER, write_report
from ehs_app.study import Condition, condition_graph
from ehs_controller.backstepping import Gains
from ehs_controller.reference import DEFAULT_REFERENCE
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_observer.sources import MODES
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import BackendOptions, TuningSettings, run_session


@dataclass(frozen=True)
class ReproduceProfile:
    """The conditions the paper's experiment is reproduced under (a condition of the study)."""

    condition: Condition
    why: str = ''


REPRODUCE_PROFILES = {
    'paper': ReproduceProfile(Condition('paper', plant='paper'),
                              why='the paper\'s model and Table 3'),
    # The conditions of ./ehs study that came closest to the paper's findings (docs/fidelity.md):
    # the rig plant, 9 s episodes (one reading of "9 s per cycle"), and a Kalman design that
    # allows for model error (q = 0.1 V instead of 0.01 V).
    'rig': ReproduceProfile(Condition('rig', duration_s=9.0, observer_q_v=0.1),
                            why='the rig plant, 9 s episodes and a Kalman design with '
                            'q = 0.1 V: the conditions of docs/fidelity.md closest to the '
                            'paper\'s findings'),
}


def reproduce(out: Path, *, graph: bool = False, iterations: int = 250, workers: int = 1,
              docs: Path | None = None, log: Callable[[str], None] = print,
              progress: Callable[[int, int, float, int, float], None] | None = None,
              profile: str = 'paper') -> Path:
    """Run everything into ``out``; returns the path of the combined report."""
    from ehs_episodes.graph import init_ros, run_graph_episode
    from ehs_pso_tuner.evaluators import evaluator_for
    prof = REPRODUCE_PROFILES[profile]
    condition = prof.condition
    plant = condition.plant
    out.mkdir(parents=True, exist_ok=True)
    nodes = condition_graph(condition, out)  # one process per node (the confirmations)
    rows, confirm = [], []
    init_ros()
    for mode in MODES:
        settings = TuningSettings(
            episode=EpisodeSpec(mode=mode, duration_s=condition.duration_s),
            pso=PsoSettings(iterations=iterations),
            backend=BackendOptions(kind='graph' if graph else 'twin',
                                   graph=replace(nodes, deployment='composed'),
                                   workers=workers))
        session = out / mode
        log(f'tuning {mode} states ({settings.backend.kind}, 5 x {iterations}) into {session} '
            '...')
        t0 = time.perf_counter()
        r = run_session(session, settings, evaluator_for(settings),
                        resume=(session / 'settings.json').exists(), progress=progress)
        wall = time.perf_counter() - t0
        log(f'  best {r.best_fitness:.3f} with k = {r.best_gains}, {r.evaluations} evaluations, '
            f'{wall:.0f} s')
        report = write_report(session)
        rows.append((mode, r, wall, report))
        for reference in (DEFAULT_REFERENCE, 'square:200:1000:1'):
            spec = replace(settings.spec(Gains(*r.best_gains)), reference=reference)
            bag = out / 'confirm' / f'{mode}-{reference.split(":")[0]}'
            shutil.rmtree(bag, ignore_errors=True)
            res = run_graph_episode(spec, bag, options=nodes)
            g = res.data.metrics()
            tw = run_twin(spec, GraphRecords.for_graph(nodes)).metrics()
            confirm.append((mode, reference, g, abs(g.itae_n_s2 - tw.itae_n_s2)))
            log(f'  graph {reference}: ITAE {g.itae_n_s2:.3f} (twin gap {confirm[-1][3]:.2e})')
    lines = ['# Reproducing the paper', '',
             'Produced by `./ehs reproduce' + (' --graph' if graph else '')
             + (f' --profile {profile}' if profile != 'paper' else '') + '`: Table 2 PSO '
             f'(5 particles x {iterations} iterations, c1 = c2 = 2, w = 0.8, bounds [0 0 0] to '
             f'[15000 500 100], personal-best PSO) on a 1000 N step, ITAE over '
             f'{condition.duration_s:g} s episodes at '
             '1 ms, the paper\'s noise (10 N load cell; 42.5 kPa pressures), the same noise '
             'seed for every episode'
             + (f'; {prof.why}' if profile != 'paper' else '') + '.', '',
             '| | paper, measured | this, measured | paper, estimated | this, estimated |',
             '| --- | --- | --- | --- | --- |']
    m, k = rows[0][1], rows[1][1]
    lines += [
        f'| best ITAE [N s^2] | {PAPER["measured"]["fitness"]} | {m.best_fitness:.2f} | '
        f'{PAPER["kalman"]["fitness"]} | {k.best_fitness:.2f} |',
        f'| k1, k2, k3 | {", ".join(map(str, PAPER["measured"]["gains"]))} | '
        f'{", ".join(f"{v:.1f}" for v in m.best_gains)} | '
        f'{", ".join(map(str, PAPER["kalman"]["gains"]))} | '
        f'{", ".join(f"{v:.1f}" for v in k.best_gains)} |',
        f'| evaluations | 250 cycles | {m.evaluations} | 250 cycles | {k.evaluations} |',
        f'| tuning wall time | 37.5 min (rig) | {rows[0][2]:.0f} s | 37.5 min (rig) | '
        f'{rows[1][2]:.0f} s |', '',
        '| confirmation over the graph | ITAE [N s^2] | rise 10-90 % [s] | overshoot [%] | '
        'steady-state error [N] | twin gap [N s^2] |', '| --- | ---: | ---: | ---: | ---: | ---: |']
    for mode, reference, g, gap in confirm:
        lines.append(f'| {mode}, {reference} | {g.itae_n_s2:.2f} | {g.rise_time_s:.3f} | '
                     f'{g.overshoot_pct:.2f} | {g.steady_state_error_n:.2f} | {gap:.1e} |')
    if plant == 'paper':
        lines += ['', 'Why the numbers differ from the paper (details in docs/tuning.md):', '',
                  '- At a 1 ms period the differentiated load cell (measured x2) carries tens '
                  'of kN/s of noise, so measured states give a chattering valve; the Kalman '
                  'observer does not, so here estimated states win by far (the paper: 1 % '
                  'worse).',
                  '- The simulated plant is the very model the observer is built on: no model '
                  'error.',
                  '- k2 and k3 end on their Table 2 upper bounds: the bounds stop the swarm.']
    else:
        lines += ['', f'The {plant} plant differs from the reduced model the observer and the '
                  'controller are built on: real model error (docs/fidelity.md).']
    lines += ['- ITAE grows with the episode length and the noise floor (~8 T^2/2 N s^2 from '
              f'10 N of noise alone): {condition.duration_s:g} s episodes here, 9 s cycles on the '
              'rig.']
    lines += ['', 'Session reports (figures as in the paper):', '']
    for mode, _r, _w, report in rows:
        lines.append(f'- {mode}: [{report.relative_to(out)}]({report.relative_to(out)})')
    summary = out / 'README.md'
    summary.write_text('\n'.join(lines) + '\n')
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        for mode, _r, _w, report in rows:
            dest = docs / mode
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(report.parent, dest, ignore=shutil.ignore_patterns('*_bag'))
        text = summary.read_text().replace('/report/report.md', '/report.md')
        (docs / 'README.md').write_text(text)
    return summary

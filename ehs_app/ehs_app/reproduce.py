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
from ehs_common.metrics import EpisodeMetrics
from ehs_controller.backstepping import Gains
from ehs_controller.reference import DEFAULT_REFERENCE
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import Deployment, GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_observer.sources import PAPER_MODES
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import SessionResult, run_session
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings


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


@dataclass(frozen=True)
class TunedMode:
    """One mode's session: its result, how long it took, its report."""

    mode: str
    result: SessionResult
    wall_s: float
    report: Path


@dataclass(frozen=True)
class Confirmation:
    """The best gains of a mode run again over the graph on one reference."""

    mode: str
    reference: str
    metrics: EpisodeMetrics   # from the graph episode's bag
    twin_gap: float           # |graph ITAE - twin ITAE| [N s^2]


@dataclass(frozen=True)
class ReproduceRun:
    """What :func:`run` did: the inputs of the combined report."""

    profile: str
    graph: bool
    iterations: int
    tuned: tuple[TunedMode, ...]
    confirmations: tuple[Confirmation, ...]


def reproduce(out: Path, *, graph: bool = False, iterations: int = 250, workers: int = 1,
              docs: Path | None = None, log: Callable[[str], None] = print,
              progress: Callable[[int, int, float, int, float], None] | None = None,
              profile: str = 'paper') -> Path:
    """Run everything into ``out``; returns the path of the combined report."""
    done = run(out, graph=graph, iterations=iterations, workers=workers, log=log,
               progress=progress, profile=profile)
    summary = out / 'README.md'
    summary.write_text('\n'.join(render(done, out)) + '\n')
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        for t in done.tuned:
            dest = docs / t.mode
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(t.report.parent, dest, ignore=shutil.ignore_patterns('*_bag'))
        text = summary.read_text().replace('/report/report.md', '/report.md')
        (docs / 'README.md').write_text(text)
    return summary


def run(out: Path, *, graph: bool = False, iterations: int = 250, workers: int = 1,
        log: Callable[[str], None] = print,
        progress: Callable[[int, int, float, int, float], None] | None = None,
        profile: str = 'paper') -> ReproduceRun:
    """Tune each mode (its session and report under ``out/MODE``) and confirm its best gains
    over the graph on the step and the square."""
    from ehs_episodes.graph import init_ros
    from ehs_pso_tuner.backends import evaluator_for
    condition = REPRODUCE_PROFILES[profile].condition
    out.mkdir(parents=True, exist_ok=True)
    nodes = condition_graph(condition, out)  # one process per node (the confirmations)
    tuned, specs = [], []
    init_ros()
    for mode in PAPER_MODES:
        settings = TuningSettings(
            episode=EpisodeSpec(mode=mode, duration_s=condition.duration_s),
            pso=PsoSettings(iterations=iterations),
            backend=BackendOptions(kind='graph' if graph else 'twin',
                                   graph=replace(nodes, deployment=Deployment.COMPOSED),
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
        tuned.append(TunedMode(mode, r, wall, write_report(session)))
        specs += [replace(settings.spec(Gains(*r.best_gains)), reference=reference)
                  for reference in (DEFAULT_REFERENCE, 'square:200:1000:1')]
    log(f'confirming the best gains of both modes over the graph ({len(specs)} episodes) ...')
    confirmations = _confirm(specs, out, nodes)
    for c in confirmations:
        log(f'  graph {c.mode}, {c.reference}: ITAE {c.metrics.itae_n_s2:.3f} (twin gap '
            f'{c.twin_gap:.2e})')
    return ReproduceRun(profile, graph, iterations, tuned=tuple(tuned),
                        confirmations=tuple(confirmations))


def _confirm(specs: list[EpisodeSpec], out: Path, nodes: GraphOptions) -> list[Confirmation]:
    """The graph episodes of ``specs`` on one graph, each recorded under ``out/confirm`` and
    scored from its bag, beside the twin's episode on the same parameter files."""
    from ehs_episodes.graph import run_graph_episodes
    bags = [out / 'confirm' / f'{s.mode}-{s.reference.split(":")[0]}' for s in specs]
    for bag in bags:
        shutil.rmtree(bag, ignore_errors=True)
    records = GraphRecords.for_graph(nodes)
    results = run_graph_episodes(list(zip(specs, bags, strict=True)), options=nodes)
    out_list = []
    for spec, result in zip(specs, results, strict=True):
        g = result.data.metrics()
        tw = run_twin(spec, records).metrics()
        out_list.append(Confirmation(spec.mode, spec.reference, g,
                                     abs(g.itae_n_s2 - tw.itae_n_s2)))
    return out_list


def render(done: ReproduceRun, out: Path) -> list[str]:
    """The combined report's lines: Table 3 beside the paper's, the confirmations, why the
    numbers differ, the session reports (linked relative to ``out``)."""
    prof = REPRODUCE_PROFILES[done.profile]
    duration = prof.condition.duration_s
    lines = ['# Reproducing the paper', '',
             'Produced by `./ehs reproduce' + (' --graph' if done.graph else '')
             + (f' --profile {done.profile}' if done.profile != 'paper' else '')
             + '`: Table 2 PSO '
             f'(5 particles x {done.iterations} iterations, c1 = c2 = 2, w = 0.8, bounds [0 0 0] '
             'to [15000 500 100], personal-best PSO) on a 1000 N step, ITAE over '
             f'{duration:g} s episodes at '
             '1 ms, the paper\'s noise (10 N load cell; 42.5 kPa pressures), the same noise '
             'seed for every episode'
             + (f'; {prof.why}' if done.profile != 'paper' else '') + '.', '']
    lines += _table3(done)
    lines += ['', '| confirmation over the graph | ITAE [N s^2] | rise 10-90 % [s] | '
              'overshoot [%] | steady-state error [N] | twin gap [N s^2] |',
              '| --- | ---: | ---: | ---: | ---: | ---: |']
    for c in done.confirmations:
        g = c.metrics
        lines.append(f'| {c.mode}, {c.reference} | {g.itae_n_s2:.2f} | {g.rise_time_s:.3f} | '
                     f'{g.overshoot_pct:.2f} | {g.steady_state_error_n:.2f} | '
                     f'{c.twin_gap:.1e} |')
    lines += _why_they_differ(prof.condition.plant, duration)
    lines += ['', 'Session reports (figures as in the paper):', '']
    for t in done.tuned:
        lines.append(f'- {t.mode}: [{t.report.relative_to(out)}]({t.report.relative_to(out)})')
    return lines


def _table3(done: ReproduceRun) -> list[str]:
    """Table 3: the paper's and this run's best of each mode."""
    (m, m_wall), (k, k_wall) = ((t.result, t.wall_s) for t in done.tuned)
    return [
        '| | paper, measured | this, measured | paper, estimated | this, estimated |',
        '| --- | --- | --- | --- | --- |',
        f'| best ITAE [N s^2] | {PAPER["measured"]["fitness"]} | {m.best_fitness:.2f} | '
        f'{PAPER["kalman"]["fitness"]} | {k.best_fitness:.2f} |',
        f'| k1, k2, k3 | {", ".join(map(str, PAPER["measured"]["gains"]))} | '
        f'{", ".join(f"{v:.1f}" for v in m.best_gains)} | '
        f'{", ".join(map(str, PAPER["kalman"]["gains"]))} | '
        f'{", ".join(f"{v:.1f}" for v in k.best_gains)} |',
        f'| evaluations | 250 cycles | {m.evaluations} | 250 cycles | {k.evaluations} |',
        f'| tuning wall time | 37.5 min (rig) | {m_wall:.0f} s | 37.5 min (rig) | '
        f'{k_wall:.0f} s |']


def _why_they_differ(plant: str, duration_s: float) -> list[str]:
    if plant == 'paper':
        lines = ['', 'Why the numbers differ from the paper (details in docs/tuning.md):', '',
                 '- At a 1 ms period the differentiated load cell (measured x2) carries tens '
                 'of kN/s of noise, so measured states give a chattering valve; the Kalman '
                 'observer does not, so here estimated states win by far (the paper: 1 % '
                 'worse).',
                 '- The simulated plant is the very model the observer is built on: no model '
                 'error.',
                 '- k2 and k3 end on their Table 2 upper bounds: the bounds stop the swarm.']
    else:
        lines = ['', f'The {plant} plant differs from the reduced model the observer and the '
                 'controller are built on: real model error (docs/fidelity.md).']
    return lines + ['- ITAE grows with the episode length and the noise floor (~8 T^2/2 N s^2 '
                    f'from 10 N of noise alone): {duration_s:g} s episodes here, 9 s cycles on '
                    'the rig.']

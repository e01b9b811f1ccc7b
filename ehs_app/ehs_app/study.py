"""The paper's experiment under conditions a rig has, and how tuned gains transfer (issue 12).

For each condition (plant profile, sample period, sensor noise, the derivative behind measured
x2, episode length) a PSO session per mode runs in the twin with Table 2's swarm; every
session is a directory under ``out`` (resumable like any session). Then the gains tuned on
the paper plant run on the rig plant and the reverse, each mode, step and square. Writes
``out/README.md`` (the tables) and ``out/fidelity.png``.
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehs_common.metrics import EpisodeMetrics
from ehs_common.parameters import PERIOD_S, ParameterError
from ehs_controller.backstepping import Gains
from ehs_controller.reference import DEFAULT_REFERENCE
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_observer.sources import MODES
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import read_log
from ehs_pso_tuner.session_settings import PENALTY, BackendOptions, TuningSettings

SQUARE = 'square:200:1000:1'


@dataclass(frozen=True)
class Condition:
    """One row of the study: a plant and how it is sampled and sensed."""

    name: str
    plant: str = 'rig'
    period_s: float = 1e-3
    duration_s: float = 2.0
    cutoff_hz: float = 0.0          # low-pass on the measured force derivative (0: off)
    white_noise: bool = False       # rig: white per-sample noise instead of band-limited
    observer_q_v: float = 0.0       # the Kalman design's process noise q [V] (0: its default)

    def params_text(self) -> str:
        """The ros__parameters file of the condition ('' when none is needed)."""
        plant = []
        if self.plant == 'rig' and self.white_noise:
            plant.append('band_limited_noise: false')
        text = ''
        if plant:
            text += '/**/plant_sim:\n  ros__parameters:\n' + ''.join(f'    {line}\n'
                                                                   for line in plant)
        if self.observer_q_v:
            text += (f'/**/observer:\n  ros__parameters:\n    process_noise_v: '
                     f'{self.observer_q_v!r}\n')
        return text


CONDITIONS = (
    Condition('paper, 1 ms, 2 s', plant='paper'),
    Condition('rig, 1 ms, 2 s'),
    Condition('rig, 0.5 ms', period_s=5e-4),
    Condition('rig, 0.2 ms', period_s=2e-4),
    Condition('rig, 0.1 ms', period_s=1e-4),
    Condition('rig, white noise', white_noise=True),
    Condition('rig, x2 filtered 50 Hz', cutoff_hz=50.0),
    Condition('rig, Kalman q 0.1 V', observer_q_v=0.1),
    Condition('rig, 1.8 s episodes', duration_s=1.8),
    Condition('rig, 9 s episodes', duration_s=9.0),
    Condition('paper, 9 s episodes', plant='paper', duration_s=9.0),
    Condition('rig, Kalman q 0.1 V, 9 s episodes', observer_q_v=0.1, duration_s=9.0),
)


@dataclass(frozen=True)
class Row:
    """A tuned mode under a condition."""

    condition: str
    mode: str
    fitness: float
    gains: tuple[float, float, float]
    metrics: EpisodeMetrics
    within_1pct_iteration: int
    first_fitness: float
    wall_s: float


def condition_graph(c: Condition, out: Path) -> GraphOptions:
    """The graph options of a condition; its parameter file (if it needs one) written to
    ``out/params.yaml``."""
    text = c.params_text()
    params = ''
    if text:
        path = out / 'params.yaml'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        params = str(path.resolve())
    return GraphOptions(plant=c.plant, params_file=params)


def _spec(c: Condition, mode: str, gains: Gains | None = None,
          reference: str = DEFAULT_REFERENCE) -> EpisodeSpec:
    return EpisodeSpec(gains=gains or Gains(), mode=mode, period_s=c.period_s,
                       duration_s=c.duration_s, derivative_cutoff_hz=c.cutoff_hz,
                       reference=reference)


def _convergence(session: Path) -> tuple[int, float, float]:
    """(iteration at which the best fitness came within 1 % of its final value, the best of
    iteration 0, the episodes' wall time in all [s])."""
    entries = read_log(session)
    best_by_it: dict[int, float] = {}
    for e in entries:
        best_by_it[e.iteration] = min(best_by_it.get(e.iteration, math.inf), e.fitness)
    running, trace = math.inf, []
    for it in sorted(best_by_it):
        running = min(running, best_by_it[it])
        trace.append((it, running))
    final = trace[-1][1]
    first = next(it for it, f in trace if f <= 1.01 * final)
    return first, trace[0][1], sum(e.wall_s for e in entries)


def tune(c: Condition, mode: str, out: Path, iterations: int,
         progress: Callable[[int, int, float, int, float], None] | None) -> Row:
    """One PSO session (Table 2's swarm, ``iterations`` long) and the best gains' metrics."""
    from ehs_pso_tuner.evaluators import TwinEvaluator  # (rclpy: only when a study runs)
    session = out / mode
    graph = condition_graph(c, out)
    settings = TuningSettings(episode=_spec(c, mode), pso=PsoSettings(iterations=iterations),
                              backend=BackendOptions(kind='twin', graph=graph))
    r = run_session(session, settings, TwinEvaluator,
                    resume=(session / 'settings.json').exists(), progress=progress)
    data = run_twin(_spec(c, mode, Gains(*r.best_gains)), GraphRecords.for_graph(graph))
    within, first, wall = _convergence(session)
    return Row(c.name, mode, r.best_fitness, r.best_gains, data.metrics(), within, first, wall)


@dataclass(frozen=True)
class Transfer:
    """Gains tuned on one plant, run on another."""

    mode: str
    tuned_on: str
    run_on: str
    reference: str
    metrics: EpisodeMetrics
    end: str


def transfer(rows: dict[tuple[str, str], Row], tuned: dict[str, Condition],
             out: Path, modes: tuple[str, ...] = MODES) -> list[Transfer]:
    """Each mode's gains tuned on each plant, run on each plant, on the step and the square."""
    result = []
    for mode in modes:
        for tuned_on, c_tuned in tuned.items():
            gains = Gains(*rows[(c_tuned.name, mode)].gains)
            for run_on, c_run in tuned.items():
                records = GraphRecords.for_graph(condition_graph(c_run, out / 'transfer' / run_on))
                for reference in (DEFAULT_REFERENCE, SQUARE):
                    data = run_twin(_spec(c_run, mode, gains, reference), records)
                    result.append(Transfer(mode, tuned_on, run_on, reference, data.metrics(),
                                           data.end.name))
    return result


def _figure(rows: list[Row], path: Path) -> None:
    modes = tuple(dict.fromkeys(r.mode for r in rows))
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = list(dict.fromkeys(r.condition for r in rows))
    fig, ax = plt.subplots(figsize=(9, 4.2))
    width = 0.8 / max(len(modes), 1)
    for i, mode in enumerate(modes):
        vals = [next((r.fitness for r in rows if r.condition == n and r.mode == mode), np.nan)
                for n in names]
        ax.bar(np.arange(len(names)) + (i - (len(modes) - 1) / 2) * width, vals, width,
               label=f'{mode} states')
    ax.axhspan(427.76, 433.17, color='0.6', alpha=0.4, label='paper, Table 3 (428-433)')
    ax.set_yscale('log')
    ax.set_xticks(np.arange(len(names)), names, rotation=30, ha='right', fontsize=8)
    ax.set_ylabel('best ITAE [N s^2]')
    ax.set_title('The paper\'s PSO (Table 2) under each condition, twin', fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: float, spec: str = '.3g') -> str:
    return 'n/a' if not math.isfinite(v) else format(v, spec)


def write_tables(rows: list[Row], transfers: list[Transfer], iterations: int, out: Path) -> Path:
    """The study's README (both tables) and its figure."""
    lines = ['# The paper\'s experiment under conditions a rig has', '',
             f'Produced by `./ehs study --iterations {iterations}`: Table 2\'s PSO (5 particles x '
             f'{iterations} iterations, c1 = c2 = 2, w = 0.8, bounds [0 0 0] to [15000 500 100]) '
             'per mode on the 1000 N step, ITAE, in the twin, the same noise seed for every '
             'episode. Rise time, overshoot and steady-state error are those of the best gains '
             'on the step.', '',
             '| condition | mode | best ITAE [N s^2] | k1, k2, k3 | rise [s] | overshoot [%] '
             '| ss error [N] | iteration within 1 % | ITAE at iteration 0 | episodes wall [s] |',
             '| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |']
    for r in rows:
        m = r.metrics
        best = f'{r.fitness:.2f}' if r.fitness < PENALTY else 'penalty: every candidate failed'
        first = f'{r.first_fitness:.1f}' if r.first_fitness < PENALTY else 'penalty'
        lines.append(f'| {r.condition} | {r.mode} | {best} | '
                     f'{r.gains[0]:.0f}, {r.gains[1]:.1f}, {r.gains[2]:.1f} | '
                     f'{_fmt(m.rise_time_s)} | {_fmt(m.overshoot_pct, ".2f")} | '
                     f'{_fmt(m.steady_state_error_n, ".1f")} | {r.within_1pct_iteration} | '
                     f'{first} | {r.wall_s:.0f} |')
    lines += ['', '## Gain transfer', '',
              'Gains tuned on one plant (the first plain condition of each) run on the other: '
              'ITAE, overshoot, steady-state error and how the episode ended (a safety trip or '
              'a safe hold is not COMPLETED).', '',
              '| mode | tuned on | run on | reference | ITAE [N s^2] | overshoot [%] | '
              'ss error [N] | end |', '| --- | --- | --- | --- | ---: | ---: | ---: | --- |']
    for t in transfers:
        m = t.metrics
        itae = f'{m.itae_n_s2:.2f}' if t.end == 'COMPLETED' else \
            f'({m.itae_n_s2:.2f} over the {m.duration_s:.2f} s it ran)'
        lines.append(f'| {t.mode} | {t.tuned_on} | {t.run_on} | {t.reference} | '
                     f'{itae} | {_fmt(m.overshoot_pct, ".2f")} | '
                     f'{_fmt(m.steady_state_error_n, ".1f")} | {t.end} |')
    _figure(rows, out / 'fidelity.png')
    lines += ['', '![best ITAE per condition](fidelity.png)', '']
    path = out / 'README.md'
    path.write_text('\n'.join(lines))
    (out / 'study.json').write_text(json.dumps({
        'rows': [{**dataclasses.asdict(r), 'metrics': r.metrics.as_dict()} for r in rows],
        'transfers': [{**dataclasses.asdict(t), 'metrics': t.metrics.as_dict()}
                      for t in transfers]}, indent=1))
    return path


def study(out: Path, *, iterations: int = 250, conditions: tuple[Condition, ...] = CONDITIONS,
          modes: tuple[str, ...] = MODES, log: Callable[[str], None] = print,
          progress: Callable[[int, int, float, int, float], None] | None = None) -> Path:
    """Run every condition in each of ``modes`` (each session in ``out/cNN/MODE``, resumed
    if there), the transfer table, and write the report. Raises ParameterError for an
    unknown mode."""
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ParameterError(f'study modes are some of {", ".join(MODES)}, got '
                             f'{",".join(modes) or "none"}')
    rows: list[Row] = []
    for i, c in enumerate(conditions, 1):
        for mode in modes:
            log(f'[{i}/{len(conditions)}] {c.name}, {mode} states ...')
            row = tune(c, mode, out / f'c{i:02d}', iterations, progress)
            rows.append(row)
            log(f'  best ITAE {row.fitness:.2f} at k = {row.gains[0]:.0f}, {row.gains[1]:.1f}, '
                f'{row.gains[2]:.1f} ({row.wall_s:.0f} s)')
    by_key = {(r.condition, r.mode): r for r in rows}
    # The transfer runs between each plant's first plain condition (default period, sensors,
    # derivative and observer).
    plants = {c.plant: c for c in reversed(conditions)
              if c.period_s == PERIOD_S and not c.cutoff_hz and not c.white_noise
              and not c.observer_q_v}
    transfers = transfer(by_key, plants, out, modes) if len(plants) > 1 else []
    path = write_tables(rows, transfers, iterations, out)
    for t in transfers:
        log(f'  {t.mode:8s} tuned on {t.tuned_on:5s} run on {t.run_on:5s} {t.reference:18s} '
            f'ITAE {t.metrics.itae_n_s2:9.2f}  overshoot {_fmt(t.metrics.overshoot_pct, ".1f")} '
            f'%  end {t.end}')
    return path

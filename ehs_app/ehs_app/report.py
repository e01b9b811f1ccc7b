"""Figures and a Markdown report of a tuning session (matplotlib, headless).

Figures follow the paper's: fitness against iteration (Fig 5), gains against iteration
(Fig 6), the step response with the best gains (Fig 7) and its states (Fig 8), the square-wave
response (Fig 9) and its states (Fig 10). The step figures come from the best episode's own
bag; the square wave is a validation episode with the best gains, run in the twin (which
equals the graph to 1e-6 N, tests/test_graph.py) and recorded as a bag under report/.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehs_controller.backstepping import Gains
from ehs_episodes.bag_io import BagError, read_episode
from ehs_episodes.episode import EpisodeData
from ehs_pso_tuner.session_log import LogEntry, read_log
from ehs_pso_tuner.session_settings import SessionError, TuningSettings

PAPER: dict[str, dict[str, Any]] = {
    'measured': {'fitness': 427.76, 'gains': (13550.7, 483.54, 32.03)},
    'kalman': {'fitness': 433.17, 'gains': (14510.07, 401.77, 27.49)},
}


class ReportError(RuntimeError):
    """The session cannot be reported; the message says why."""


@dataclass
class SessionView:
    """What a report needs from a session directory."""

    path: Path
    settings: TuningSettings
    entries: list[LogEntry]
    notes: list[str]

    @classmethod
    def load(cls, path: Path) -> SessionView:
        """Read settings and log; missing episodes and bags become notes, not errors."""
        settings_file = path / 'settings.json'
        if not settings_file.exists():
            raise ReportError(f'{path} is not a tuning session (no settings.json)')
        try:
            settings = TuningSettings.from_json(json.loads(settings_file.read_text()))
        except (json.JSONDecodeError, TypeError, KeyError) as exc:
            raise ReportError(f'{settings_file} is unreadable: {exc}') from None
        try:
            entries = read_log(path)
        except SessionError as exc:
            raise ReportError(str(exc)) from None
        if not entries:
            raise ReportError(f'{path} has no logged evaluations yet')
        notes = []
        expected = settings.pso.particles * settings.pso.iterations
        if len(entries) < expected:
            notes.append(f'the session is incomplete: {len(entries)} of {expected} evaluations '
                         'logged (resume it with ./ehs tune --resume)')
        missing = [e.bag for e in entries if e.bag and not (path / e.bag).exists()]
        if missing:
            notes.append(f'{len(missing)} episode bags are missing (e.g. {missing[0]})')
        return cls(path, settings, entries, notes)

    def best(self) -> LogEntry:
        """The best logged evaluation."""
        return min(self.entries, key=lambda e: e.fitness)

    def per_iteration(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(iterations, best-so-far fitness, iteration minimum, best-so-far gains (n x 3))."""
        its = sorted({e.iteration for e in self.entries})
        best_f, it_min, best_g = [], [], []
        f, g = math.inf, [math.nan] * 3
        for it in its:
            batch = [e for e in self.entries if e.iteration == it]
            m = min(batch, key=lambda e: e.fitness)
            if m.fitness < f:
                f, g = m.fitness, m.gains
            best_f.append(f)
            it_min.append(m.fitness)
            best_g.append(g)
        return np.array(its), np.array(best_f), np.array(it_min), np.array(best_g)


def _plt() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def fig_fitness(v: SessionView, out: Path) -> Path:
    """Fig 5: fitness against iteration."""
    plt = _plt()
    its, best_f, it_min, _ = v.per_iteration()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    pen = v.settings.penalty
    ok = it_min < pen
    ax.plot(its[ok], it_min[ok], '.', ms=3, color='0.6', label='best of the iteration')
    ax.plot(its, np.where(best_f < pen, best_f, np.nan), lw=2, label='best so far (Gbest)')
    finite = it_min[ok]
    if len(finite) and finite.max() > 10 * finite.min() > 0:
        ax.set_yscale('log')
    ax.set_xlabel('iteration')
    ax.set_ylabel(f'{v.settings.fitness.upper()} [N s^2]' if v.settings.fitness == 'itae'
                  else v.settings.fitness.upper())
    ax.set_title(f'Fitness against iteration ({v.settings.episode.mode} states, pbest '
                 f'{v.settings.pso.pbest})', fontsize=10)
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=8)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def fig_gains(v: SessionView, out: Path) -> Path:
    """Fig 6: the best gains so far against iteration."""
    plt = _plt()
    its, _, _, g = v.per_iteration()
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axes):
        ax.plot(its, g[:, i], lw=1.5)
        ax.axhline(v.settings.pso.upper[i], color='0.7', ls=':', lw=1)
        ax.set_ylabel(f'k{i + 1} [1/s]')
        ax.grid(alpha=0.3)
    axes[0].set_title('Best gains so far against iteration (dotted: upper bound)', fontsize=10)
    axes[-1].set_xlabel('iteration')
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def fig_response(data: EpisodeData, out: Path, title: str) -> Path:
    """Figs 7 and 9: reference, measured and true force."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6), constrained_layout=True)
    ax.plot(data.t_s, data.reference_n, 'k--', lw=1.2, label='reference')
    ax.plot(data.t_s, data.force_n, lw=0.7, alpha=0.8, label='measured force')
    if not np.all(np.isnan(data.true_force_n)):
        ax.plot(data.t_s, data.true_force_n, lw=1.3, label='true force')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('force [N]')
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def fig_states(data: EpisodeData, out: Path, title: str, area_head_m2: float,
               area_rod_m2: float, period_s: float) -> Path:
    """Figs 8 and 10: the states handed to the controller against sensor-derived and true ones."""
    plt = _plt()
    t = data.t_s
    measured_x3 = data.p1_pa * area_head_m2 - data.p2_pa * area_rod_m2
    measured_x2 = np.gradient(data.force_n, period_s)
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True, constrained_layout=True)
    rows = ((data.force_n, data.x1_n, data.true_force_n, 'x1 = F [N]'),
            (measured_x2, data.x2_n_per_s, data.true_x2_n_per_s, 'x2 = dF/dt [N/s]'),
            (measured_x3, data.x3_n, data.true_x3_n, 'x3 = P1 A1 - P2 A2 [N]'))
    for ax, (meas, state, truth, label) in zip(axes, rows, strict=True):
        ax.plot(t, meas, lw=0.5, color='0.65', label='from the sensors')
        if not np.all(np.isnan(truth)):
            ax.plot(t, truth, lw=2.2, color='tab:green', alpha=0.5, label='true')
        ax.plot(t, state, lw=0.8, color='tab:purple', label='given to the controller')
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].set_ylim(*_robust_limits(data.true_x2_n_per_s, data.x2_n_per_s))
    axes[0].legend(fontsize=8, loc='lower right')
    axes[0].set_title(title, fontsize=10)
    axes[-1].set_xlabel('time [s]')
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _robust_limits(*series: np.ndarray) -> tuple[float, float]:
    """Y limits that show the signals, not the sensor-derivative noise."""
    vals = np.concatenate([s[np.isfinite(s)] for s in series if np.any(np.isfinite(s))])
    lo, hi = float(np.min(vals)), float(np.max(vals))
    pad = 0.1 * (hi - lo or 1.0)
    return lo - pad, hi + pad


def validation_episode(v: SessionView, gains: Gains, reference: str, out: Path) -> EpisodeData:
    """A twin episode with these gains (as the session ran), recorded as a bag and read back."""
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_episodes.twin import run_twin
    from ehs_episodes.twin_bag import write_twin_bag
    s = v.settings
    spec = dataclasses.replace(s.spec(gains), reference=reference)
    import shutil
    shutil.rmtree(out, ignore_errors=True)
    write_twin_bag(run_twin(spec, GraphRecords.for_graph(s.backend.graph)), out,
                   spec)
    return read_episode(out)


def write_report(session: Path) -> Path:
    """Figures and report.md under SESSION/report/; returns the report's path."""
    from ehs_common.parameters import PlantParameters
    v = SessionView.load(session)
    out = session / 'report'
    out.mkdir(exist_ok=True)
    s = v.settings
    e = s.episode
    best = v.best()
    gains = Gains(*best.gains)
    figs = {'fitness': fig_fitness(v, out / 'fig5_fitness.png'),
            'gains': fig_gains(v, out / 'fig6_gains.png')}
    p = PlantParameters()
    step = None
    if best.bag and (session / best.bag).exists():
        try:
            step = read_episode(session / best.bag)
            v.notes.extend(f'best episode bag {best.bag}: {n}' for n in step.notes)
        except BagError as exc:
            v.notes.append(f'the best episode bag {best.bag} is unreadable ({exc}); '
                           're-ran it in the twin')
    if step is None:
        step = validation_episode(v, gains, e.reference, out / 'best_step_bag')
    k = f'k = {gains.k1:.1f}, {gains.k2:.2f}, {gains.k3:.2f}'
    figs['step'] = fig_response(step, out / 'fig7_step.png', f'{e.reference} with the best '
                                f'gains ({k}), {e.mode} states')
    figs['step_states'] = fig_states(step, out / 'fig8_step_states.png',
                                     f'States on the step ({e.mode} mode)', p.area_head_m2,
                                     p.area_rod_m2, e.period_s)
    square = validation_episode(v, gains, 'square:200:1000:1', out / 'square_bag')
    figs['square'] = fig_response(square, out / 'fig9_square.png',
                                  f'square 200 <-> 1000 N at 1 Hz, best gains ({k})')
    figs['square_states'] = fig_states(square, out / 'fig10_square_states.png',
                                       f'States on the square wave ({e.mode} mode)',
                                       p.area_head_m2, p.area_rod_m2, e.period_s)
    ms, mq = step.metrics(), square.metrics()
    paper = PAPER.get(e.mode, PAPER['measured'])
    summary = json.loads((session / 'summary.json').read_text()) \
        if (session / 'summary.json').exists() else {}
    wall = summary.get('wall_s')
    lines = [
        f'# Tuning session `{session.name}`', '',
        f'{e.mode} states, {s.fitness.upper()} on `{e.reference}`, {e.duration_s:g} s episodes at '
        f'{e.period_s * 1e3:g} ms, noise {"on" if e.noise else "off"} (seed {e.seed}); PSO '
        f'{s.pso.particles} particles x {s.pso.iterations} iterations, c1 = {s.pso.c1:g}, '
        f'c2 = {s.pso.c2:g}, w = {s.pso.inertia:g}, Pbest {s.pso.pbest}, swarm seed '
        f'{s.pso.seed}; backend {s.backend.describe()}.', '',
        *(f'> {n}' for n in v.notes), '' if v.notes else '',
        '| | this session | paper (Table 3) |', '| --- | --- | --- |',
        f'| best fitness | {best.fitness:.3f} | {paper["fitness"]} |',
        f'| gains k1, k2, k3 | {gains.k1:.2f}, {gains.k2:.3f}, {gains.k3:.3f} | '
        f'{", ".join(f"{g:g}" for g in paper["gains"])} |',
        f'| episode length | {e.duration_s:g} s | 9 s cycle (rig) |',
        f'| sample period | {e.period_s * 1e3:g} ms | not stated |',
        f'| noise | {"10 N load cell, 42.5 kPa pressures" if e.noise else "off"} | the rig |',
        f'| evaluations | {len(v.entries)} | 250 cycles |',
        f'| wall time | {wall:.0f} s |' if wall is not None else '| wall time | ? |',
        '', '| validation (best gains) | ITAE [N s^2] | rise 10-90 % [s] | overshoot [%] | '
        'steady-state error [N] |', '| --- | ---: | ---: | ---: | ---: |',
        f'| step ({e.reference}) | {ms.itae_n_s2:.2f} | {ms.rise_time_s:.3f} | '
        f'{ms.overshoot_pct:.2f} | {ms.steady_state_error_n:.2f} |',
        f'| square 200 <-> 1000 N, 1 Hz | {mq.itae_n_s2:.2f} | {mq.rise_time_s:.3f} | '
        f'{mq.overshoot_pct:.2f} | {mq.steady_state_error_n:.2f} |',
        '| paper, step | | 0.4 | none | |', '| paper, square | | 0.35 | not significant | |', '',
        *(f'![{name}]({path.name})' for name, path in figs.items()), '']
    report = out / 'report.md'
    report.write_text('\n'.join(lines))
    return report

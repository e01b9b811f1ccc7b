"""A tuning session: ``./ehs tune``."""
from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ehs_app.cli.common import (
    Interrupted,
    add_episode_options,
    add_graph_options,
    default_bag,
    episode_spec,
    graph_options,
    interrupted_inside,
    progress_printer,
)
from ehs_pso_tuner.optimizers import OPTIMIZERS
from ehs_pso_tuner.robust import RobustSettings

if TYPE_CHECKING:
    from ehs_pso_tuner.session_settings import TuningSettings


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    t = sub.add_parser('tune', help='a tuning session (graph by default, --twin in-process)')
    add_episode_options(t)
    t.add_argument('--optimizer', choices=OPTIMIZERS, default=OPTIMIZERS[0],
                   help="pso: the paper's swarm; cma: CMA-ES (cma); de: differential evolution "
                   '(scipy); all take --particles per iteration and --iterations')
    t.add_argument('--particles', type=int, default=5, help='candidates per iteration')
    t.add_argument('--robust', default='', metavar='RULE',
                   help='score each candidate over scenarios: mean | worst | cvar:ALPHA (the '
                   'mean of the worst ALPHA share) | failures-then-cvar:ALPHA (fewer failed '
                   'scenarios always better, then the CVaR); twin sessions only')
    t.add_argument('--plant-draws', type=int, default=0, metavar='N',
                   help='robust: N simulated plants drawn (Latin hypercube) within --vary '
                   'and --vary-intervals')
    t.add_argument('--vary', default='', metavar='NAME=FRACTION,...',
                   help='robust: plant values and their relative +/- ranges, e.g. '
                   'bulk_modulus_pa=0.3,valve_flow_gain_m3_per_s_v=0.2')
    t.add_argument('--vary-intervals', default='', metavar='PARAMS',
                   help='robust: vary each value ./ehs identify fitted within its 95 %% '
                   'interval (PARAMS: the file it wrote with --out; its .intervals.json '
                   'beside it holds them)')
    t.add_argument('--noise-seeds', default='', metavar='S,...',
                   help="robust: noise seeds (default: the episode's --seed)")
    t.add_argument('--references', default='', metavar='REF,...',
                   help="robust: references, e.g. step:1000,square:200:1800:1 (default: the "
                   "episode's)")
    t.add_argument('--draw-seed', type=int, default=0, help='robust: seed of the plant draws')
    t.add_argument('--iterations', type=int, default=250)
    t.add_argument('--pbest', choices=('personal', 'iteration'), default='personal',
                   help="personal: standard PSO; iteration: the paper's best of the iteration")
    t.add_argument('--pso-seed', type=int, default=0, help='seed of the swarm')
    t.add_argument('--lower', default='0,0,0', help='lower bounds of k1,k2,k3 (kept > 0)')
    t.add_argument('--upper', default='15000,500,100', help='upper bounds of k1,k2,k3')
    t.add_argument('--max-velocity', type=float, default=0.0,
                   help='velocity clamp as a fraction of each range (0 = off)')
    t.add_argument('--stall', type=int, default=0, help='stop after N iterations without gain')
    t.add_argument('--fitness', choices=('itae', 'iae', 'ise', 'itse'), default='itae')
    t.add_argument('--workers', type=int, default=1,
                   help='local Dask worker processes (each with a graph instance of its own in '
                   'a ROS domain of its own; with --twin, each runs twin batches)')
    t.add_argument('--cluster', default='', metavar='ADDRESS',
                   help='a running Dask scheduler (tcp://HOST:8786) whose workers run the '
                   'episodes (docs/scaling.md)')
    add_graph_options(t)
    t.add_argument('--twin', action='store_true', help='episodes in-process, no DDS')
    t.add_argument('--twin-bags', action='store_true', help='with --twin: record bags too')
    t.add_argument('--screen', default='', metavar='PARAMS',
                   help='on a rig: run each candidate first on the twin of this identified '
                   'model (./ehs identify --out); one predicted to trip a safety limit or to '
                   'chatter is not sent to the rig, and the log says so')
    t.add_argument('--session', help='new session directory (default bags/session-...)')
    t.add_argument('--resume', metavar='SESSION', help='continue this session')
    t.set_defaults(func=cmd_tune)


def _robust(a: argparse.Namespace) -> RobustSettings:
    """The robust settings from the flags (ParameterError with the reason)."""
    from ehs_common.parameters import ParameterError
    vary = []
    for item in filter(None, a.vary.split(',')):
        name, eq, fraction = item.partition('=')
        try:
            vary.append((name.strip(), float(fraction)))
        except ValueError:
            eq = ''
        if not eq:
            raise ParameterError(f'--vary takes NAME=FRACTION,..., got {item!r}')
    try:
        seeds = tuple(int(s) for s in filter(None, a.noise_seeds.split(',')))
    except ValueError:
        raise ParameterError(f'--noise-seeds takes integers, got {a.noise_seeds!r}') from None
    intervals: tuple[tuple[str, float, float], ...] = ()
    if a.vary_intervals:
        from ehs_identification.parameter_out import read_intervals
        intervals = read_intervals(a.vary_intervals)
    return RobustSettings(rule=a.robust, plant_draws=a.plant_draws, vary=tuple(vary),
                          intervals=intervals,
                          seeds=seeds, references=tuple(filter(None, a.references.split(','))),
                          draw_seed=a.draw_seed)


def tune_settings(a: argparse.Namespace) -> TuningSettings:
    """The session's settings from the flags (ParameterError with the reason)."""
    from ehs_pso_tuner.pso import PsoSettings
    from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings
    lo = tuple(float(v) for v in a.lower.split(','))
    hi = tuple(float(v) for v in a.upper.split(','))
    return TuningSettings(
        episode=episode_spec(a), fitness=a.fitness, optimizer=a.optimizer,
        robust=_robust(a),
        pso=PsoSettings(particles=a.particles, iterations=a.iterations, pbest=a.pbest,
                        seed=a.pso_seed, lower=lo, upper=hi,
                        max_velocity_fraction=a.max_velocity, stall_iterations=a.stall),
        backend=BackendOptions(kind='twin' if a.twin else 'graph', graph=graph_options(a),
                               workers=a.workers, twin_bags=a.twin_bags, cluster=a.cluster,
                               screen_params=str(Path(a.screen).resolve()) if a.screen else ''))


def cmd_tune(a: argparse.Namespace) -> int:
    """A PSO tuning session on the graph (or the twin); every episode recorded and scored."""
    from ehs_pso_tuner.session import Evaluator, run_session
    from ehs_pso_tuner.session_settings import SessionError

    if a.resume and a.session:
        print('error: give the session either with --session or as --resume SESSION',
              file=sys.stderr)
        return 2
    if a.params_file:  # refused before a session directory is made
        from ehs_episodes.node_parameters import load_checked
        load_checked(a.params_file)
    session = Path(a.resume or a.session or default_bag('session'))
    settings = tune_settings(a)
    from ehs_pso_tuner.backends import evaluator_for
    from ehs_pso_tuner.session_settings import resumed_settings, saved_settings
    try:  # what runs: on resume, the session's own merge of the saved and these settings
        runs = resumed_settings(saved_settings(session), settings) if a.resume else settings
    except SessionError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    factory: Callable[[TuningSettings], Evaluator] = evaluator_for(runs)
    if runs.backend.kind == 'graph' and not runs.backend.distributed:
        from ehs_episodes.graph import init_ros
        init_ros()  # (a Dask worker starts rclpy in its own ROS domain)
    how = runs.backend.describe()
    print(f'{"resuming" if a.resume else "tuning"} session {session} ({how})', file=sys.stderr,
          flush=True)
    try:
        try:
            r = run_session(session, settings, factory, resume=bool(a.resume),
                            progress=progress_printer())
        except RuntimeError as exc:  # (a signal a binding turned into its own error?)
            if (stop := interrupted_inside(exc)) is not None:
                raise stop from exc
            raise
    except Interrupted as exc:
        from ehs_pso_tuner.session_log import read_log
        print(f'\ninterrupted ({exc}): the graph is stopped; session {session} kept with '
              f'{len(read_log(session))} evaluations; continue it with: ./ehs tune --resume '
              f'{session}', file=sys.stderr)
        return exc.exit_code
    except SessionError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except RuntimeError as exc:  # GraphError: e.g. a real rig's latched safety fault
        print(f'error: {exc}\nthe session is kept: fix the rig, then resume it with '
              f'--resume {session}', file=sys.stderr)
        return 1
    k = r.best_gains
    print(f'best gains     k1 = {k[0]:.2f}, k2 = {k[1]:.3f}, k3 = {k[2]:.3f}')
    print(f'best fitness   {r.best_fitness:.4f} ({settings.fitness}, pbest {settings.pso.pbest})')
    print(f'evaluations    {r.evaluations} ({r.new_evaluations} in this run, {r.penalties} '
          f'penalised), {r.iterations} iterations')
    if settings.backend.screen_params:
        from ehs_pso_tuner.session_log import OutcomeKind, read_log
        held = sum(e.kind == OutcomeKind.SCREENED.value for e in read_log(session))
        print(f'screened       {held} candidates held back (the identified twin predicted a '
              'trip or chatter)')
    print(f'wall time      {r.wall_s:.1f} s')
    print(f'session        {session}  (episodes/, log/, evaluations.jsonl, summary.json)')
    return 0 if math.isfinite(r.best_fitness) and r.penalties < r.evaluations else 1

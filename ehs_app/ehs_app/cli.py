"""The project's command line (``./ehs ...``): episodes on the graph or the twin, node runner.

Exit codes: 0 success, 1 the episode failed (a node fell silent, the plant faulted), 2 bad
usage or a refused setting.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from ehs_common.metrics import EpisodeMetrics
from ehs_common.parameters import PERIOD_S, ParameterError
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import BRIDGE_PORT, DEPLOYMENTS, RIGS, GraphOptions
from ehs_observer.sources import MODES
from ehs_plant_sim.options import CLOCK_MODES

ESTIMATE_TRANSIENT_S = 0.5  # state errors are reported after this start-up transient

ROOT = Path(os.environ.get('EHS_ROOT', Path.cwd()))


def _add_episode_options(p: argparse.ArgumentParser) -> None:
    d = EpisodeSpec()  # the one source of the defaults
    p.add_argument('--gains', default=','.join(f'{k:g}' for k in dataclasses.astuple(d.gains)),
                   help='K1,K2,K3 (default %(default)s)')
    p.add_argument('--reference', default=d.reference,
                   help='step:F | square:LOW:HIGH:HZ | sine:MEAN:AMP:HZ | ramp:F0:F1:T [N, Hz, s] '
                   '(default %(default)s)')
    p.add_argument('--duration', type=float, default=d.duration_s,
                   help='episode length [s] (default %(default)s)')
    p.add_argument('--period', type=float, default=d.period_s,
                   help='control period [s] (default %(default)s)')
    p.add_argument('--noise', choices=('on', 'off'), default='on' if d.noise else 'off',
                   help='sensor noise')
    p.add_argument('--seed', type=int, default=d.seed, help='noise seed')
    p.add_argument('--mode', choices=MODES, default=d.mode,
                   help='state source: sensors + differentiator, or the Kalman observer '
                   '(default %(default)s)')
    p.add_argument('--cutoff', type=float, default=d.derivative_cutoff_hz,
                   help='low-pass corner on the force derivative [Hz], 0 = off')


def _spec(a: argparse.Namespace) -> EpisodeSpec:
    return EpisodeSpec(gains=Gains.parse(a.gains), reference=a.reference, duration_s=a.duration,
                       period_s=a.period, noise=a.noise == 'on', seed=a.seed, mode=a.mode,
                       derivative_cutoff_hz=a.cutoff)


def format_metrics(m: EpisodeMetrics) -> str:
    """The figures a person reads after an episode."""
    return '\n'.join([
        f'  ITAE (eq 21)        {m.itae_n_s2:12.3f} N s^2',
        f'  IAE                 {m.iae_n_s:12.3f} N s',
        f'  rise time 10-90 %   {m.rise_time_s:12.4f} s',
        f'  overshoot           {m.overshoot_pct:12.3f} %',
        f'  steady-state error  {m.steady_state_error_n:12.3f} N',
        f'  samples             {m.samples:12d}   ({m.duration_s:g} s)'])


def _default_bag(kind: str) -> Path:
    return ROOT / 'bags' / f'{kind}-{time.strftime("%Y%m%d-%H%M%S")}-{os.getpid()}'


def cmd_episode(a: argparse.Namespace) -> int:
    """Run one episode on the graph (or the twin), print its metrics from the bag."""
    spec = _spec(a)
    bag = None
    if a.twin:
        from ehs_episodes.node_parameters import GraphRecords
        from ehs_episodes.twin import run_twin
        records = GraphRecords.from_file(a.params_file, a.namespace)  # as the graph's nodes
        run_twin(EpisodeSpec(duration_s=spec.period_s * 3))  # compile the numba kernels first
        t0 = time.perf_counter()
        data = run_twin(spec, records)
        wall = time.perf_counter() - t0
        where = 'in-process twin (no bag)'
        if a.bag:
            from ehs_episodes.bag_io import read_episode
            from ehs_episodes.twin_bag import write_twin_bag
            write_twin_bag(data, Path(a.bag), spec)
            data = read_episode(a.bag)  # print what the bag holds, as for the graph
            where = f'twin, bag: {a.bag}'
    else:
        from ehs_episodes.graph import GraphError, init_ros, run_graph_episode
        bag = Path(a.bag) if a.bag else _default_bag('episode')
        init_ros()
        graph = _graph_options(a)
        print(f'starting the graph ({graph.describe()}, namespace {a.namespace or "/"}) ...',
              file=sys.stderr, flush=True)
        try:
            res = run_graph_episode(spec, bag, namespace=a.namespace, options=graph)
        except GraphError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        data, wall = res.data, res.loop_wall_s
        where = f'bag: {bag}  (episode with set-up and bag read-back: {res.wall_s:.2f} s wall)'
        if 'latency_p50_ms' in res.rig:
            r = res.rig
            where += (f'\n  realtime loop       latency p50 {r["latency_p50_ms"]} ms, p99 '
                      f'{r["latency_p99_ms"]} ms, max {r["latency_max_ms"]} ms; '
                      f'{r["misses_per_10k"]} missed deadlines per 10 000 periods')
    m = data.metrics()
    print(f'episode {spec.reference}, mode {spec.mode}, gains {spec.gains.k1:g},{spec.gains.k2:g},'
          f'{spec.gains.k3:g}, period {spec.period_s * 1e3:g} ms, noise '
          f'{"on" if spec.noise else "off"}, seed {spec.seed}')
    print(format_metrics(m))
    print(f'  loop wall time      {wall:12.3f} s   (real-time factor '
          f'{m.duration_s / wall if wall > 0 else float("inf"):.2f}x)')
    if (spec.mode == 'kalman' or not np.all(np.isnan(data.true_x2_n_per_s))) and \
            np.any(data.t_s >= ESTIMATE_TRANSIENT_S):
        rms2, rms3 = data.estimation_rms(after_s=ESTIMATE_TRANSIENT_S)
        print(f'  state error RMS     x2 {rms2:10.1f} N/s, x3 {rms3:8.1f} N   (t >= '
              f'{ESTIMATE_TRANSIENT_S:g} s, against the ground truth)')
    for note in data.notes:
        print(f'  note: {note}')
    print(where)
    plot_dir = Path(a.bag) if a.bag else (bag if not a.twin else None)
    if a.plot and plot_dir is not None:
        from ehs_episodes.plots import plot_episode
        png = plot_episode(data, plot_dir / 'episode.png',
                           f'{spec.reference}, k = {spec.gains.k1:g}, {spec.gains.k2:g}, '
                           f'{spec.gains.k3:g}; {spec.period_s * 1e3:g} ms; noise '
                           f'{"on" if spec.noise else "off"}; ITAE {m.itae_n_s2:.1f} N s^2')
        print(f'figure: {png}')
    if a.json:
        Path(a.json).write_text(json.dumps(m.as_dict(), indent=2))
    return 0 if data.end.ok else 1


def cmd_run(a: argparse.Namespace) -> int:
    """Start one node the way ``ros2 run`` does, through the ament index."""
    from ehs_episodes.graph import GraphError, executable
    try:
        path = executable(a.package, a.executable)
    except (GraphError, Exception) as exc:  # noqa: BLE001 (PackageNotFoundError too)
        print(f'error: {exc}', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.execv(path, [path, *a.args])
    return 0  # not reached


def cmd_params(_a: argparse.Namespace) -> int:
    """Print the shared Table 1 parameter file."""
    from ehs_common.parameters import parameter_file_text
    print(parameter_file_text(), end='')
    return 0


def cmd_design(a: argparse.Namespace) -> int:
    """Print the linearised model, the observer gains and the poles for the parameter file."""
    from ehs_common.parameters import replace_validated
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_observer.kalman import design

    np.set_printoptions(precision=5, suppress=False, linewidth=100)
    path = Path(a.params) if a.params else None
    records = GraphRecords.from_file(path)
    params, kalman = records.observer_plant, records.kalman
    period = a.period if a.period is not None else records.observer.period_s
    if a.linearisation is not None:
        kalman = replace_validated(kalman, linearisation=a.linearisation)
    if a.operating_force is not None:
        kalman = replace_validated(kalman, operating_force_n=a.operating_force)
    d = design(params, kalman, period)
    x1op = 0.0 if kalman.linearisation == 'eq13' else kalman.operating_force_n
    print(f'parameters: {path or "Table 1 defaults"}; linearisation {kalman.linearisation} at '
          f'x1 = {x1op:g} N, x2 = {kalman.operating_force_rate_n_per_s:g} N/s; '
          f'q = {kalman.process_noise_v:g} V, r = {kalman.measurement_noise_n:g} N; '
          f'T = {period * 1e3:g} ms')
    print('A =\n', d.a)
    print('B =', d.b.ravel(), '  C =', d.c.ravel())
    print('plant poles [rad/s]:', np.round(d.plant_poles(), 3))
    print('continuous Kalman gain K (eqs 16-17):', d.k_continuous.ravel(),
          '  (the paper prints [0.0589 0.173 -0.395]: 0.0589 is a misprint of 0.589)')
    print('continuous observer poles [rad/s]:', np.round(d.observer_poles(), 3))
    print('discrete (ZOH) Ad =\n', d.ad)
    print('Bd =', d.bd.ravel())
    print('discrete Kalman gain L:', d.l_discrete.ravel())
    print('discrete error poles |z|:', np.round(np.abs(d.discrete_poles()), 6),
          ' -> equivalent [rad/s] (aliased at this rate):',
          np.round(np.log(d.discrete_poles().astype(complex)) / period, 3))
    print('steady-state posterior std [N, N/s, N]:', np.sqrt(np.diag(d.p_post)))
    return 0


def _progress_printer(stream=sys.stderr):  # noqa: ANN001, ANN202
    """Progress on a terminal: iteration, best fitness, episodes per second, ETA."""
    tty = stream.isatty()
    state = {'last': 0.0}

    def show(iteration: int, iterations: int, best: float, new: int, wall: float) -> None:
        now = time.monotonic()
        last = iteration >= iterations
        if not tty and not last and now - state['last'] < 10.0:
            return
        state['last'] = now
        rate = new / wall if wall > 0 else 0.0
        eta = ''
        if new and iteration:
            eta = f'ETA {(iterations - iteration) * wall / iteration:6.0f} s'
        line = (f'iteration {iteration:4d}/{iterations}  best {best:12.4f}  '
                f'{rate:6.2f} episodes/s  {eta}')
        stream.write(('\r' + line) if tty else line + '\n')
        if tty and last:
            stream.write('\n')
        stream.flush()
    return show


def cmd_tune(a: argparse.Namespace) -> int:
    """A PSO tuning session on the graph (or the twin); every episode recorded and scored."""
    from ehs_pso_tuner.pso import PsoSettings
    from ehs_pso_tuner.session import (
        SETTINGS_FILE,
        BackendOptions,
        SessionError,
        TuningSettings,
        run_session,
    )

    if a.resume and a.session:
        print('error: give the session either with --session or as --resume SESSION',
              file=sys.stderr)
        return 2
    if a.params_file:  # refused before a session directory is made
        from ehs_episodes.node_parameters import load_checked
        load_checked(a.params_file)
    session = Path(a.resume or a.session or _default_bag('session'))
    lo = tuple(float(v) for v in a.lower.split(','))
    hi = tuple(float(v) for v in a.upper.split(','))
    settings = TuningSettings(
        episode=_spec(a), fitness=a.fitness,
        pso=PsoSettings(particles=a.particles, iterations=a.iterations, pbest=a.pbest,
                        seed=a.pso_seed, lower=lo, upper=hi,
                        max_velocity_fraction=a.max_velocity, stall_iterations=a.stall),
        backend=BackendOptions(kind='twin' if a.twin else 'graph', graph=_graph_options(a),
                               workers=a.workers, twin_bags=a.twin_bags))
    if settings.backend.kind == 'graph':
        from ehs_episodes.graph import init_ros
        from ehs_pso_tuner.evaluators import GraphEvaluator
        init_ros()
        factory = GraphEvaluator
    else:
        from ehs_pso_tuner.evaluators import TwinEvaluator
        factory = TwinEvaluator
    saved = session / SETTINGS_FILE
    backend = settings.backend
    if a.resume and saved.exists():  # the rig of a resumed session is the saved one
        was = TuningSettings.from_json(json.loads(saved.read_text())).backend.graph
        backend = dataclasses.replace(backend, graph=dataclasses.replace(
            backend.graph, rig=was.rig, clock_mode=was.clock_mode,
            device=backend.graph.device or was.device))
    how = backend.describe()
    print(f'{"resuming" if a.resume else "tuning"} session {session} ({how})', file=sys.stderr,
          flush=True)
    try:
        r = run_session(session, settings, factory, resume=bool(a.resume),
                        progress=_progress_printer())
    except Interrupted as exc:
        from ehs_pso_tuner.session import read_log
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
    print(f'wall time      {r.wall_s:.1f} s')
    print(f'session        {session}  (episodes/, log/, evaluations.jsonl, summary.json)')
    return 0 if math.isfinite(r.best_fitness) and r.penalties < r.evaluations else 1


def cmd_score(a: argparse.Namespace) -> int:
    """Recompute fitness from bags; for a session, check every logged fitness against its bag."""
    from ehs_episodes.bag_io import BagError, read_episode
    from ehs_pso_tuner.session import SETTINGS_FILE

    path = Path(a.path)
    if (path / SETTINGS_FILE).exists():
        from ehs_pso_tuner.session_check import check_session
        c = check_session(path)
        print(f'{path}: {c.evaluations} evaluations, {c.rescored} re-scored from their bags in '
              f'{c.wall_s:.1f} s, {c.without_bag} without a bag, {len(c.problems)} problems'
              + ('' if c.problems else ': the log, the bags and the session bag agree'))
        return 1 if c.problems else 0
    try:
        data = read_episode(path)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'{path}:')
    print(format_metrics(data.metrics()))
    for note in data.notes:
        print(f'  note: {note}')
    return 0


def cmd_report(a: argparse.Namespace) -> int:
    """Write the paper's figures and a Markdown report for a session."""
    from ehs_app.report import ReportError, write_report
    try:
        path = write_report(Path(a.session))
    except ReportError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'report: {path}')
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    """Publish a bag's messages at the recorded pace (or --rate times it), with clock.

    A session plays as its sequence of episodes, each preceded by its TuningEvaluation on
    ``ehs/tuning/evaluation``.
    """
    from ehs_app.replay import BagPlayer, play_session
    from ehs_episodes.bag_io import BagError
    from ehs_episodes.graph import init_ros

    init_ros()
    path = Path(a.bag)
    topics = a.topics.split(',') if a.topics else None
    if (path / 'settings.json').exists():
        try:
            n = play_session(path, rate=a.rate, topics=topics, namespace=a.namespace,
                             log=lambda m: print(m, flush=True))
        except BagError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        print(f'replayed {n} episodes of {path}')
        return 0
    try:
        player = BagPlayer(path, rate=a.rate, topics=topics, start_s=a.start,
                           namespace=a.namespace)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'replaying {len(player.rows)} messages of {a.bag} on {len(player.pubs)} topics at '
          f'{a.rate:g}x', file=sys.stderr)
    for note in player.notes:
        print(f'  note: {note}', file=sys.stderr)
    try:
        while True:
            stats = player.play()
            late = np.array(stats.lateness_s) * 1e6
            print(f'published {stats.messages} messages in {stats.duration_s:.2f} s; lateness '
                  f'median {np.median(late):.0f} us, p99 {np.percentile(late, 99):.0f} us')
            if not a.loop:
                return 0
    except Interrupted as exc:
        return exc.exit_code
    finally:
        player.destroy_node()


def cmd_reproduce(a: argparse.Namespace) -> int:
    """The paper's experiment end to end (tune both modes, confirm on the graph, report)."""
    from ehs_app.reproduce import reproduce
    from ehs_pso_tuner.session import SessionError
    out = Path(a.out) if a.out else _default_bag('reproduce')
    try:
        path = reproduce(out, graph=a.graph, iterations=a.iterations, workers=a.workers,
                         docs=Path(a.docs) if a.docs else None,
                         log=lambda m: print(m, flush=True), progress=_progress_printer())
    except SessionError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    print(f'report: {path}')
    return 0


def cmd_reestimate(a: argparse.Namespace) -> int:
    """Replay an episode into an observer with other settings; compare the estimates."""
    from ehs_app.reestimate import reestimate
    from ehs_episodes.bag_io import BagError
    from ehs_episodes.graph import init_ros
    init_ros()
    overrides = [f'mode:={a.mode}', *(a.set or [])]
    try:
        r = reestimate(Path(a.bag), overrides, after_s=a.after)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(f'{a.bag} re-estimated with {" ".join(overrides)}; RMS error against the '
          f'{r.against} (t >= {a.after:g} s):')
    print(f'  x2: new {r.rms_x2_new:10.2f} N/s   recorded {r.rms_x2_recorded:10.2f} N/s')
    print(f'  x3: new {r.rms_x3_new:10.2f} N     recorded {r.rms_x3_recorded:10.2f} N')
    return 0


def _add_graph_options(p: argparse.ArgumentParser) -> None:
    g = GraphOptions()  # the one source of the defaults
    p.add_argument('--deployment', choices=DEPLOYMENTS,
                   default=g.deployment, help='one process per node; all in one; observer + '
                   'controller in one; rig + observer + controller in one (default %(default)s)')
    p.add_argument('--composed', action='store_true', help='same as --deployment composed')
    p.add_argument('--rig', choices=RIGS, default=g.rig,
                   help='the simulator node, or the hardware bridge (default %(default)s)')
    p.add_argument('--clock', choices=CLOCK_MODES, default=g.clock_mode,
                   help='simulator clock (the bridge is always realtime)')
    p.add_argument('--device', default='', help='bridge: HOST:PORT of the rig I/O box '
                   '(default: start a simulated device on loopback)')
    p.add_argument('--key-file', default='', help='bridge with --device: the shared HMAC key')
    p.add_argument('--bridge-port', type=int, default=0,
                   help=f'UDP port the bridge binds to (default: {BRIDGE_PORT} with --device, '
                   'else any free one), on its bind_host: 127.0.0.1 unless a --params file sets it')
    p.add_argument('--rt-priority', type=int, default=0,
                   help='SCHED_FIFO priority of the loop processes, 1..99 (default off)')
    p.add_argument('--params', dest='params_file', default='',
                   help='a ros__parameters YAML for the nodes, loaded last (e.g. the rig\'s '
                   'safety.* limits)')


def _graph_options(a: argparse.Namespace) -> GraphOptions:
    clock = 'realtime' if a.rig == 'bridge' else a.clock
    return GraphOptions(deployment='composed' if a.composed else a.deployment, rig=a.rig,
                        clock_mode=clock, device=a.device, key_file=a.key_file,
                        bridge_port=a.bridge_port, rt_priority=a.rt_priority,
                        params_file=str(Path(a.params_file).resolve()) if a.params_file else '')


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``./ehs``."""
    p = argparse.ArgumentParser(prog='ehs', description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest='command', required=True)
    e = sub.add_parser('episode', help='run one step episode and print its metrics')
    _add_episode_options(e)
    e.add_argument('--bag', help='rosbag2 directory to write (default bags/episode-...)')
    e.add_argument('--namespace', default='', help='run the graph under this namespace')
    _add_graph_options(e)
    e.add_argument('--twin', action='store_true', help='in-process twin, no DDS')
    e.add_argument('--json', help='also write the metrics to this JSON file')
    e.add_argument('--no-plot', dest='plot', action='store_false',
                   help='do not write episode.png next to the bag')
    e.set_defaults(func=cmd_episode)
    r = sub.add_parser('run', help='start one node: ehs run PACKAGE EXECUTABLE [--ros-args ...]')
    r.add_argument('package')
    r.add_argument('executable')
    r.add_argument('args', nargs=argparse.REMAINDER)
    r.set_defaults(func=cmd_run)
    d = sub.add_parser('design', help='print the observer design for a parameter file')
    d.add_argument('--params', help='a ros__parameters YAML (default: Table 1)')
    d.add_argument('--period', type=float, default=None,
                   help=f"sample period [s] (default: the file's period_s, else {PERIOD_S:g})")
    d.add_argument('--linearisation', choices=('exact', 'eq13'), default=None,
                   help="exact | eq13 (default: the file's, else exact)")
    d.add_argument('--operating-force', type=float, help='x1op [N] (default 1000)')
    d.set_defaults(func=cmd_design)
    t = sub.add_parser('tune', help='a PSO tuning session (graph by default, --twin in-process)')
    _add_episode_options(t)
    t.add_argument('--particles', type=int, default=5)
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
    t.add_argument('--workers', type=int, default=1, help='graph instances in parallel')
    _add_graph_options(t)
    t.add_argument('--twin', action='store_true', help='episodes in-process, no DDS')
    t.add_argument('--twin-bags', action='store_true', help='with --twin: record bags too')
    t.add_argument('--session', help='new session directory (default bags/session-...)')
    t.add_argument('--resume', metavar='SESSION', help='continue this session')
    t.set_defaults(func=cmd_tune)
    sc = sub.add_parser('score', help='recompute fitness from a bag or a whole session')
    sc.add_argument('path')
    sc.set_defaults(func=cmd_score)
    pl = sub.add_parser('replay', help="play a bag back on its topics (like ros2 bag play --clock)")
    pl.add_argument('bag')
    pl.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    pl.add_argument('--topics', help='comma-separated topics to play (default all)')
    pl.add_argument('--start', type=float, default=0.0, help='skip the first S seconds')
    pl.add_argument('--loop', action='store_true', help='play again and again')
    pl.add_argument('--namespace', default='', help='publish under this namespace')
    pl.set_defaults(func=cmd_replay)
    rr = sub.add_parser('reproduce', help="the paper's experiment: tune both modes, report")
    rr.add_argument('--graph', action='store_true',
                    help='tune over the graph (composed; ~15 min a mode) instead of the twin')
    rr.add_argument('--iterations', type=int, default=250)
    rr.add_argument('--workers', type=int, default=1, help='with --graph: graph instances')
    rr.add_argument('--out', help='output directory (default bags/reproduce-...)')
    rr.add_argument('--docs', help='also copy the reports (figures, no bags) here')
    rr.set_defaults(func=cmd_reproduce)
    re_ = sub.add_parser('reestimate', help='replay an episode into an observer with other '
                         'settings and compare its estimates')
    re_.add_argument('bag')
    re_.add_argument('--mode', default='kalman', choices=MODES)
    re_.add_argument('--set', action='append', metavar='NAME:=VALUE',
                     help='observer parameter, e.g. process_noise_v:=0.1 (repeatable)')
    re_.add_argument('--after', type=float, default=0.0, help='compare from this time on [s]')
    re_.set_defaults(func=cmd_reestimate)
    rp = sub.add_parser('report', help="a session's figures (the paper's Figs 5-10) and report")
    rp.add_argument('session')
    rp.set_defaults(func=cmd_report)
    pp = sub.add_parser('params', help='print the shared Table 1 parameter file')
    pp.set_defaults(func=cmd_params)
    return p


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM; ``exit_code`` is the shell's 128 + signal number."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


def _raise_interrupted(signum: int, _frame: object) -> None:
    raise Interrupted(signum)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``./ehs``."""
    args = build_parser().parse_args(argv)
    # Both signals unwind the stack, so that every graph started is stopped on the way out.
    signal.signal(signal.SIGINT, _raise_interrupted)
    signal.signal(signal.SIGTERM, _raise_interrupted)
    try:
        return args.func(args)
    except ParameterError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f'\ninterrupted ({exc}): {args.command} stopped, its node processes with it',
              file=sys.stderr)
        return exc.exit_code


if __name__ == '__main__':
    sys.exit(main())

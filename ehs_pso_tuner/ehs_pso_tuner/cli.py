"""The project's command line (``./ehs ...``): episodes on the graph or the twin, node runner.

Exit codes: 0 success, 1 the episode failed (a node fell silent, the plant faulted), 2 bad
usage or a refused setting.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from ehs_controller.backstepping import Gains
from ehs_plant_sim.parameters import ParameterError

from .episode import DEFAULT_CUTOFF_HZ, EpisodeSpec
from .metrics import EpisodeMetrics

ROOT = Path(os.environ.get('EHS_ROOT', Path.cwd()))


def _add_episode_options(p: argparse.ArgumentParser) -> None:
    p.add_argument('--gains', default='2000,500,100', help='K1,K2,K3 (default %(default)s)')
    p.add_argument('--reference', default='step:1000',
                   help='step:F | square:LOW:HIGH:HZ | sine:MEAN:AMP:HZ | ramp:F0:F1:T [N, Hz, s]')
    p.add_argument('--duration', type=float, default=2.0, help='episode length [s]')
    p.add_argument('--period', type=float, default=1e-3, help='control period [s]')
    p.add_argument('--noise', choices=('on', 'off'), default='on', help='sensor noise')
    p.add_argument('--seed', type=int, default=0, help='noise seed')
    p.add_argument('--mode', choices=('measured', 'kalman'), default='measured',
                   help='state source: sensors + differentiator, or the Kalman observer')
    p.add_argument('--cutoff', type=float, default=DEFAULT_CUTOFF_HZ,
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
        from .twin import run_twin
        run_twin(EpisodeSpec(duration_s=spec.period_s * 3))  # compile the numba kernels first
        t0 = time.perf_counter()
        data = run_twin(spec)
        wall = time.perf_counter() - t0
        where = 'in-process twin (no bag)'
        if a.bag:
            from .bag_io import read_episode
            from .twin_bag import write_twin_bag
            write_twin_bag(data, Path(a.bag), spec)
            data = read_episode(a.bag)  # print what the bag holds, as for the graph
            where = f'twin, bag: {a.bag}'
    else:
        from .graph import GraphError, init_ros, run_graph_episode
        bag = Path(a.bag) if a.bag else _default_bag('episode')
        init_ros()
        deployment = 'composed' if a.composed else 'separate'
        print(f'starting the graph ({deployment}, namespace {a.namespace or "/"}) ...',
              file=sys.stderr, flush=True)
        try:
            res = run_graph_episode(spec, bag, namespace=a.namespace, deployment=deployment)
        except GraphError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        data, wall = res.data, res.loop_wall_s
        where = f'bag: {bag}  (episode with set-up and bag read-back: {res.wall_s:.2f} s wall)'
    m = data.metrics()
    print(f'episode {spec.reference}, gains {spec.gains.k1:g},{spec.gains.k2:g},'
          f'{spec.gains.k3:g}, period {spec.period_s * 1e3:g} ms, noise '
          f'{"on" if spec.noise else "off"}, seed {spec.seed}')
    print(format_metrics(m))
    print(f'  loop wall time      {wall:12.3f} s   (real-time factor '
          f'{m.duration_s / wall if wall > 0 else float("inf"):.2f}x)')
    for note in data.notes:
        print(f'  note: {note}')
    print(where)
    plot_dir = Path(a.bag) if a.bag else (bag if not a.twin else None)
    if a.plot and plot_dir is not None:
        from .plots import plot_episode
        png = plot_episode(data, plot_dir / 'episode.png',
                           f'{spec.reference}, k = {spec.gains.k1:g}, {spec.gains.k2:g}, '
                           f'{spec.gains.k3:g}; {spec.period_s * 1e3:g} ms; noise '
                           f'{"on" if spec.noise else "off"}; ITAE {m.itae_n_s2:.1f} N s^2')
        print(f'figure: {png}')
    if a.json:
        Path(a.json).write_text(json.dumps(m.as_dict(), indent=2))
    return 1 if data.notes and any('stroke' in n for n in data.notes) else 0


def cmd_run(a: argparse.Namespace) -> int:
    """Start one node the way ``ros2 run`` does, through the ament index."""
    from .graph import GraphError, executable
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
    from ehs_plant_sim.parameters import parameter_file_text
    print(parameter_file_text(), end='')
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``./ehs``."""
    p = argparse.ArgumentParser(prog='ehs', description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest='command', required=True)
    e = sub.add_parser('episode', help='run one step episode and print its metrics')
    _add_episode_options(e)
    e.add_argument('--bag', help='rosbag2 directory to write (default bags/episode-...)')
    e.add_argument('--namespace', default='', help='run the graph under this namespace')
    e.add_argument('--composed', action='store_true', help='all nodes in one process')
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
    pp = sub.add_parser('params', help='print the shared Table 1 parameter file')
    pp.set_defaults(func=cmd_params)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``./ehs``."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())

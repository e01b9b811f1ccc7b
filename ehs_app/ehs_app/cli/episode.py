"""One episode on the graph or the twin: ``./ehs episode``."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ehs_app.cli.common import (
    ESTIMATE_TRANSIENT_S,
    add_episode_options,
    add_graph_options,
    default_bag,
    episode_spec,
    format_metrics,
    graph_options,
)
from ehs_episodes.episode import EpisodeSpec


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    e = sub.add_parser('episode', help='run one step episode and print its metrics')
    add_episode_options(e)
    e.add_argument('--bag', help='rosbag2 directory to write (default bags/episode-...)')
    e.add_argument('--namespace', default='', help='run the graph under this namespace')
    add_graph_options(e)
    e.add_argument('--twin', action='store_true', help='in-process twin, no DDS')
    e.add_argument('--json', help='also write the metrics to this JSON file')
    e.add_argument('--no-plot', dest='plot', action='store_false',
                   help='do not write episode.png next to the bag')
    e.set_defaults(func=cmd_episode)


def cmd_episode(a: argparse.Namespace) -> int:
    """Run one episode on the graph (or the twin), print its metrics from the bag."""
    return run_and_report(episode_spec(a), a)


def run_and_report(spec: EpisodeSpec, a: argparse.Namespace, kind: str = 'episode') -> int:
    """Run ``spec`` on the graph or the twin as ``a`` (the episode's flags) says, print its
    metrics read back from the bag, write its figure; the exit code."""
    bag = None
    if a.twin:
        from ehs_episodes.node_parameters import GraphRecords
        from ehs_episodes.twin import run_twin
        records = GraphRecords.for_graph(graph_options(a), a.namespace)  # as the graph's nodes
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
        from ehs_episodes.graph import init_ros, run_graph_episode
        from ehs_episodes.processes import GraphError
        bag = Path(a.bag) if a.bag else default_bag(kind)
        init_ros()
        graph = graph_options(a)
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
            if 'deadline_latency_p50_ms' in r:
                where += (f'\n  from each deadline  p50 {r["deadline_latency_p50_ms"]} ms, p99 '
                          f'{r["deadline_latency_p99_ms"]} ms, max '
                          f'{r["deadline_latency_max_ms"]} ms; {r["deadline_misses_per_10k"]} '
                          'missed per 10 000 (the wake-up included)')
            stages = {k[len('stage_'):-len('_max_ms')]: v for k, v in r.items()
                      if k.startswith('stage_')}
            if stages:
                where += ('\n  fused loop stages   longest ' + ', '.join(
                    f'{n} {v} ms' for n, v in stages.items()) + f'; late periods '
                    f'{r.get("late_periods", "0")}')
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

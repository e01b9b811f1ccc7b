"""Bring a whole graph up as one unit and run its loop: ``./ehs up`` (what ``ros2 launch``
does on a full install).

Any deployment, the simulator or the bridge, lockstep or realtime, from a parameter file:
the nodes start, the loop is configured (gains, reference, mode) and reset, and it runs
continuously (``--duration 0``, the default here) or for a duration, printing one status line
a second from the rig's diagnostics and each end of an episode (a stopped or faulted
continuous loop leaves the graph up, to be started again by its service). Ctrl-C (or
SIGTERM) ends the episode with the valve at 0 V and stops every process. While it runs, the
other verbs work on it: ``./ehs param set /controller k1 3000``, ``./ehs service call
/ehs/plant/stop``, ``./ehs record -o BAG``, ``./ehs diagnostics``.
"""
from __future__ import annotations

import argparse
import sys
import time

from ehs_app.cli.common import add_episode_options, add_graph_options, episode_spec, graph_options
from ehs_episodes.episode import EpisodeSpec


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    u = sub.add_parser('up', help='bring a whole graph up and run its loop (continuously by '
                       'default) until Ctrl-C; like ros2 launch')
    add_episode_options(u, EpisodeSpec(duration_s=1.0))
    u.set_defaults(duration=0.0)  # continuous unless told
    u.add_argument('--namespace', default='', help='the graph under this namespace')
    u.add_argument('--idle', action='store_true',
                   help='bring the graph up and configure it, but do not start the loop '
                   '(start it with ./ehs service call /ehs/plant/start_episode)')
    from ehs_app.live_view import DEFAULT_PORT
    u.add_argument('--view', type=int, nargs='?', const=DEFAULT_PORT, metavar='PORT',
                   help='also serve the graph to Foxglove on ws://127.0.0.1:PORT '
                   f'({DEFAULT_PORT}), as ./ehs view does')
    add_graph_options(u)
    u.set_defaults(func=cmd_up)


def _status_line(rig: dict[str, str], wall_s: float) -> str:
    """One line of what the rig reported last."""
    parts = [f'{wall_s:7.1f} s', f'samples {rig.get("samples_published", "?")}']
    if 'deadline_latency_p99_ms' in rig:
        parts.append(f'latency p99 {rig["deadline_latency_p99_ms"]} ms, '
                     f'{rig.get("deadline_misses_per_10k", "?")} missed / 10k')
    elif 'latency_p99_ms' in rig:
        parts.append(f'latency p99 {rig["latency_p99_ms"]} ms')
    if rig.get('fault'):
        parts.append(f'FAULT {rig["fault"]}: {rig.get("fault_reason", "")}')
    return '  '.join(parts)


def cmd_up(a: argparse.Namespace) -> int:
    """Start the graph, run the loop, report once a second, stop everything on the way out."""
    from ehs_interfaces.msg import EpisodeStatus

    from ehs_episodes.graph import EpisodeRunner, init_ros
    from ehs_episodes.processes import GraphError, GraphProcesses
    duration = a.duration
    spec = episode_spec(argparse.Namespace(**{**vars(a), 'duration': duration or 1.0}))
    graph = graph_options(a)
    init_ros()
    procs = GraphProcesses(a.namespace, graph)
    runner: EpisodeRunner | None = None
    view = None
    print(f'starting the graph ({graph.describe()}, namespace {a.namespace or "/"}) ...',
          flush=True)
    try:
        procs.start(spec)
        runner = EpisodeRunner(procs, a.namespace)
        runner.wait_ready(120.0)
        runner.prepare(spec)
        if a.view is not None:
            from ehs_app.live_view import LiveView
            view = LiveView(a.namespace, port=a.view)
            print(f'Foxglove live view on ws://127.0.0.1:{view.port} (layout '
                  'docs/foxglove/ehs_live.json)', flush=True)
        print(f'up: gains {spec.gains.k1:g},{spec.gains.k2:g},{spec.gains.k3:g}, reference '
              f'{spec.reference}, mode {spec.mode}; node logs in {procs.log_dir}', flush=True)
        if a.idle:
            print('idle: start the loop with ./ehs service call '
                  f'{runner.resolve_service_name("ehs/plant/start_episode")} '
                  "'{duration_s: 0.0}'; Ctrl-C stops the graph", flush=True)
        else:
            n = runner.start(duration)
            print(f'running {"continuously" if n == 0 else f"{n} samples"}; Ctrl-C stops it',
                  flush=True)
        t0 = last = time.monotonic()
        shown: tuple[int, int] | None = None
        names = {EpisodeStatus.RUNNING: 'running', EpisodeStatus.COMPLETED: 'completed',
                 EpisodeStatus.FAILED: 'failed'}
        while True:
            runner.spin_once(0.05)
            status = runner.status
            now = time.monotonic()
            if now - last >= 1.0:
                last = now
                print(_status_line(runner.diagnostics.get(procs.plant_node, {}), now - t0),
                      flush=True)
            if status is not None and (status.status, status.samples) != shown \
                    and status.status != EpisodeStatus.RUNNING:
                shown = (status.status, status.samples)
                print(f'episode {names.get(status.status, status.status)} after '
                      f'{status.samples} samples'
                      f'{": " + status.reason if status.reason else ""}', flush=True)
                if duration and not a.idle:  # a duration was asked for: done
                    return 0 if status.status == EpisodeStatus.COMPLETED else 1
            dead = procs.dead()
            if dead:
                raise GraphError(f'node processes exited: {dead}')
    except GraphError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    finally:
        if view is not None:
            view.close()
        if runner is not None:
            runner.abort()  # valve at 0 V before the processes go
            runner.close()
        procs.stop()

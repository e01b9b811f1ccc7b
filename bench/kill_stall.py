"""Does a process dying outside the loop stall the loop? The realtime loop's latency in
episodes where the recorder is SIGKILLed mid-episode against episodes without a kill, in one
run, for each Fast DDS transport setting of the node processes.

A realtime graph (one process per node, normal scheduling, 2 ms period as the fault tests
run it) with the rig's watchdogs at 1 s, so that a stall is measured, not cut short; the
runner does not watch the processes, so the episode goes on after the kill. Episodes alternate
kill / no kill; after a kill a new recorder is started. The rig's own figures of each episode
(the latency from measurement to command, its maximum, the periods past 20 periods) are
compared. ``--deployments separate,compiled`` runs the same with the compiled loop
(``--deployment compiled``: the loop's own figures from each deadline, which the publisher
thread, the one that talks to the dead recorder, cannot delay).
``--victims recorder,view,echo`` kills, in turn, the recorder, a live view (``./ehs view``:
a process subscribed to every topic, serving them over a WebSocket nobody reads) and a CLI
node (``./ehs topic echo`` of the measurements, its output going nowhere); a view or echo is
started before each of its kill episodes and is subscribed before the episode begins.
Run: ./ehs bench kill_stall [--episodes 10] [--transports default,UDPv4]
     [--deployments separate,compiled] [--rt-priority 0] [--rigs sim,bridge]
     [--victims recorder,view,echo]
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ehs_app.fault_drills import LoopWatch, start_realtime_graph
from ehs_common import topics
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_episodes.processes import GraphError

SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=3.0, period_s=2e-3,
                   mode='kalman')
KILL_AT_SAMPLE = 400
nan = math.nan
SLOW = {'safety.command_timeout_periods': 500, 'safety.measurement_timeout_periods': 500}


# A victim outside the graph: the command line of its process for the graph's namespace.
OUTSIDE = {'view': lambda ns: ['view', '--port', '0', '--namespace', ns],
           'echo': lambda ns: ['topic', 'echo', f'{ns}/{topics.MEASUREMENT}', '--timeout', '600']}


def measurement_readers(runner) -> set[tuple[int, ...]]:  # noqa: ANN001
    """The endpoint GIDs of the measurements' subscriptions that the runner's node knows of."""
    return {tuple(info.endpoint_gid)
            for info in runner.get_subscriptions_info_by_topic(topics.MEASUREMENT)}


def start_outside(runner, victim: str, ns: str) -> subprocess.Popen:  # noqa: ANN001
    """``victim``'s process, returned once it subscribes to the measurements (seen by the
    runner's node: discovery, not a sleep). A new subscription is one whose GID discovery did
    not know before: a count would not do, as the victim killed before stays known until its
    lease runs out, and its leaving while the new one comes leaves the count as it was."""
    before = measurement_readers(runner)
    proc = subprocess.Popen([sys.executable, '-m', 'ehs_app.cli', *OUTSIDE[victim](ns)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60.0
    while not measurement_readers(runner) - before:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise GraphError(f'the {victim} process never subscribed (exit {proc.poll()})')
        runner.spin_once(0.05)
    return proc


def run(transport: str, episodes: int, out: Path, deployment: str = 'separate',
        rt_priority: int = 0, rig: str = 'sim',
        victim: str = 'recorder') -> dict[bool, list[dict[str, float]]]:
    """Episodes with and without a kill of ``victim``; the rig's latency figures of each."""
    if transport == 'default':
        os.environ.pop('FASTDDS_BUILTIN_TRANSPORTS', None)
    else:
        os.environ['FASTDDS_BUILTIN_TRANSPORTS'] = transport  # the node processes inherit it
    ns = f'/stall_{transport.lower()}_{deployment}_{rig}_{victim}'
    node = topics.BRIDGE_NODE if rig == 'bridge' else topics.PLANT_NODE
    procs, runner = start_realtime_graph(ns, SPEC, rig=rig, watch_processes=False,
                                         params={node: SLOW}, deployment=deployment,
                                         rt_priority=rt_priority)
    got: dict[bool, list[dict[str, float]]] = {True: [], False: []}
    try:
        for i in range(2 * episodes):
            kill = i % 2 == 1
            watch = None
            outside = None
            if kill:
                if victim == 'recorder':
                    pid = procs.procs[topics.RECORDER_NODE].pid
                else:
                    outside = start_outside(runner, victim, ns)
                    pid = outside.pid
                watch = LoopWatch(ns, lambda m, _c: m >= KILL_AT_SAMPLE,
                                  lambda pid=pid: os.kill(pid, signal.SIGKILL))
            failed = 0.0
            try:
                runner.run_episode(SPEC, out / f'{rig}-{deployment}-{transport}-{victim}-{i}')
            except GraphError as exc:
                # The dead recorder's bag cannot close; anything else is a failed episode.
                failed = 0.0 if exc.end is None and kill and victim == 'recorder' else 1.0
                if failed:
                    print(f'    episode {i} failed: {str(exc).splitlines()[0]}', flush=True)
            finally:
                if watch is not None:
                    watch.close()
            diag = runner.diagnostics.get(procs.plant_node, {})
            got[kill].append({'failed': failed, **{
                k: float(diag[k]) for k in
                ('latency_p99_ms', 'latency_max_ms', 'latency_over_20_periods',
                 'deadline_latency_max_ms') if k in diag}})
            if kill:
                if watch is not None and not watch.fired:  # ended before the kill sample
                    got[kill][-1]['failed'] = 1.0
                    os.kill(pid, signal.SIGKILL)
                if outside is not None:
                    outside.wait(10)
                    continue
                procs.procs[topics.RECORDER_NODE].wait(10)
                procs.respawn(topics.RECORDER_NODE)
                runner.wait_ready(60.0)
    finally:
        runner.close()
        procs.stop()
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=10, help='of each kind, per transport')
    ap.add_argument('--transports', default='default,UDPv4',
                    help='FASTDDS_BUILTIN_TRANSPORTS of the nodes (default: shared memory + UDP)')
    ap.add_argument('--deployments', default='separate',
                    help='graph deployments to run (separate, compiled, ...)')
    ap.add_argument('--rt-priority', type=int, default=0,
                    help='SCHED_FIFO priority of the loop (default 0: normal scheduling)')
    ap.add_argument('--rigs', default='sim',
                    help='sim (the simulator), bridge (the bridge to a simulated device), or both')
    ap.add_argument('--victims', default='recorder',
                    help='what is killed, in turn: recorder, view, echo (a CLI node)')
    a = ap.parse_args()
    victims = a.victims.split(',')
    bad = sorted(set(victims) - {'recorder', *OUTSIDE})
    if bad:
        ap.error(f'unknown victims {", ".join(bad)}: choose from recorder, {", ".join(OUTSIDE)}')
    init_ros()
    sched = f'SCHED_FIFO {a.rt_priority}' if a.rt_priority else 'normal scheduling'
    print(f'realtime loop at {SPEC.period_s * 1e3:g} ms, {sched}, {" / ".join(victims)} '
          f'killed at sample {KILL_AT_SAMPLE} in every second episode ({a.episodes} of each):')
    with tempfile.TemporaryDirectory(prefix='ehs-stall-') as tmp:
        for rig, transport, deployment, victim in (
                (r, t, d, v) for r in a.rigs.split(',') for d in a.deployments.split(',')
                for t in a.transports.split(',') for v in victims):
            got = run(transport, a.episodes, Path(tmp), deployment, a.rt_priority, rig, victim)
            for kill in (False, True):
                rows = got[kill]
                worst = [r.get('latency_max_ms', float('nan')) for r in rows]
                stalls = sum(r.get('latency_over_20_periods', 0) for r in rows)
                failed = sum(r['failed'] for r in rows)
                print(f'  {rig:6s} {deployment:9s} {transport:8s} {victim:8s} '
                      f'{"kill" if kill else "none":5s}: '
                      f'max latency median '
                      f'{statistics.median(worst):7.1f} ms, worst {max(worst):7.1f} ms; p99 '
                      f'median {statistics.median(r.get("latency_p99_ms", nan) for r in rows):6.2f}'
                      ' ms; '
                      f'periods past 20: {stalls:.0f}; from each deadline, worst '
                      f'{max(r.get("deadline_latency_max_ms", float("nan")) for r in rows):6.2f}'
                      f' ms; episodes failed: {failed:.0f}', flush=True)


if __name__ == '__main__':
    main()

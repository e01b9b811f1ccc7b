"""Fault benchmark: time from each fault to 0 V at the valve, on the realtime graph.

Faults, each --repeats times, on a realtime graph with one process per node, by default at
1 kHz under SCHED_FIFO with the default safety parameters (watchdogs 20 periods; the simulated
device's own 20 ms). Under normal scheduling the 1 kHz loop stalls past 20 periods by itself
now and then (bench/realtime_latency.py); ``--rt-priority 0 --period-ms 2 --watchdog-periods
50`` is the configuration of the fault tests:

- kill -9 of the observer or the controller: the rig's command watchdog;
- kill -9 of the recorder: the tuner sees the process die and aborts the episode;
- kill -9 of the bridge: the device's own watchdog (the device is the valve);
- a non-finite valve command (a hostile publisher): the rig's command limit, at once;
- a force beyond its limit (a sensor fault): the rig's limit check at that sample.

Kill times and 0 V times are CLOCK_MONOTONIC, shared by every process. A kill of the tuner
takes its graph down with it (PR_SET_PDEATHSIG): with a bridge that is the bridge kill above.
Run: ./ehs bench fault_to_zero [--repeats 3] [--rt-priority 20] [--period-ms 1]
     [--watchdog-periods 20]
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import tempfile
import time
from pathlib import Path

import rclpy
import yaml
from ehs_interfaces.msg import ValveCommand

from ehs_app.fault_drills import VICTIMS, kill_mid_episode, start_realtime_graph
from ehs_common import topics
from ehs_common.ros_shell import LOOP_QOS
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_episodes.processes import GraphError

SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=3.0, mode='kalman',
                   reference='sine:1000:300:2')
GRAPH: dict = {}  # options for every graph: scheduling, parameter file


def _watchdog_file(periods: int, tmp: Path) -> str:
    path = tmp / 'watchdogs.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': periods, 'measurement_timeout_periods': periods}}}}))
    return str(path)


def kill_drills(repeats: int, tmp: Path) -> dict[str, list[float]]:
    """Time to 0 V [s] per victim."""
    out: dict[str, list[float]] = {}
    for victim, (rig, watch, expected) in VICTIMS.items():
        for i in range(repeats):
            procs, runner = start_realtime_graph(f'/drill_{victim}_{i}', SPEC, rig,
                                                 watch_processes=watch, **GRAPH)
            try:
                d = kill_mid_episode(procs, runner, SPEC, victim, tmp / f'{victim}{i}',
                                     timeout_s=SPEC.duration_s + 3.0)
                ok = d.path == expected and not d.before_kill
                out.setdefault(f'kill -9 {victim} ({expected})', []).append(
                    d.to_zero_s if ok else float('nan'))
                if d.before_kill:  # the loop had stopped by itself: the kill tested nothing
                    print(f'  {victim}: not counted, the loop stopped before the kill: '
                          f'{d.path}', flush=True)
                elif not ok:
                    print(f'  {victim}: {d.path} instead of {expected}: {d.error[:120]}',
                          flush=True)
            finally:
                runner.close()
                procs.stop()
    return out


def nan_drill(i: int, tmp: Path) -> float:
    """A non-finite command from a foreign publisher, 0.3 s into an episode: to 0 V [s]."""
    ns = f'/drill_nan_{i}'
    procs, runner = start_realtime_graph(ns, SPEC, 'sim', **GRAPH)
    node = rclpy.create_node('hostile', namespace=ns)
    sent: list[float] = []

    def started(_: int) -> None:
        # It appears mid-episode: one there before would stop the reset (a second publisher
        # on the valve command is refused by name).
        pub = node.create_publisher(ValveCommand, topics.VALVE_COMMAND, LOOP_QOS)
        while pub.get_subscription_count() < 1:  # the plant
            time.sleep(0.001)
        time.sleep(0.2)
        sent.append(time.monotonic())
        pub.publish(ValveCommand(sample=0, voltage_v=float('nan')))
    try:
        try:
            runner.run_episode(SPEC, tmp / f'nan{i}', on_started=started)
        except GraphError:
            pass
        rig = runner.diagnostics.get(topics.PLANT_NODE, {})
        if rig.get('fault') != 'command':
            return float('nan')
        return float(rig['valve_zero_time_s']) - sent[0]
    finally:
        node.destroy_node()
        runner.close()
        procs.stop()


def force_drill(i: int, tmp: Path) -> float:
    """The force limit set to 1100 N under a 1000 +/- 300 N sine: from the sample that crossed
    it to 0 V [s]."""
    procs, runner = start_realtime_graph(f'/drill_force_{i}', SPEC, 'sim', **GRAPH,
                                         params={'plant_sim': {'safety.force_limit_n': 1100.0}})
    try:
        try:
            runner.run_episode(SPEC, tmp / f'force{i}')
        except GraphError:
            pass
        rig = runner.diagnostics.get(topics.PLANT_NODE, {})
        if rig.get('fault') != 'force':
            return float('nan')
        return float(rig['valve_zero_time_s']) - float(rig['fault_time_s'])
    finally:
        runner.close()
        procs.stop()


def hostile_drills(repeats: int, tmp: Path) -> dict[str, list[float]]:
    """Time to 0 V [s] for a hostile command and for a sensor value beyond its limit."""
    return {'non-finite command (command limit)': [nan_drill(i, tmp) for i in range(repeats)],
            'force beyond its limit (limit check)': [force_drill(i, tmp)
                                                     for i in range(repeats)]}


def main() -> None:
    global SPEC
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--rt-priority', type=int, default=20, help='SCHED_FIFO, 0 = normal')
    ap.add_argument('--period-ms', type=float, default=1.0)
    ap.add_argument('--watchdog-periods', type=int, default=20)
    a = ap.parse_args()
    init_ros()
    SPEC = dataclasses.replace(SPEC, period_s=a.period_ms * 1e-3)
    with tempfile.TemporaryDirectory(prefix='ehs-bench-faults-') as tmp:
        GRAPH.update(rt_priority=a.rt_priority,
                     params_file=_watchdog_file(a.watchdog_periods, Path(tmp)))
        results = {**kill_drills(a.repeats, Path(tmp)), **hostile_drills(a.repeats, Path(tmp))}
    sched = f'SCHED_FIFO {a.rt_priority}' if a.rt_priority else 'normal scheduling'
    print(f'time from the fault to 0 V at the valve, {a.repeats} runs each, period '
          f'{a.period_ms:g} ms, watchdogs {a.watchdog_periods} periods, {sched}:')
    for what, times in results.items():
        ms = [t * 1e3 for t in times]
        ok = [t for t in ms if math.isfinite(t)]
        summary = (f'median {statistics.median(ok):7.1f} ms, max {max(ok):7.1f} ms'
                   if ok else 'never by this path')
        print(f'  {what:50s} {summary} ({len(ok)} of {len(ms)} runs by this path: '
              f'{", ".join(f"{t:.1f}" for t in ms)})')
    print('nan: the fault was caught by another path, or the loop stalled into a watchdog '
          'before the fault (printed above).')


if __name__ == '__main__':
    main()
